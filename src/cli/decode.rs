//! `station decode`: decode a capture and print its integrity counters.

use std::path::PathBuf;
use std::process::ExitCode;

use serde::Serialize;
use station_drivers::imu::can::CanAssembler;
use station_drivers::imu::capture::{CandumpReader, CaptureFormat, CaptureMeta, SerialCaptureReader};
use station_drivers::imu::Sample;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The capture: raw serial bytes (docs/icd.md section 1), or a candump log with --can.
    pub capture: PathBuf,
    /// The capture is a candump log of the CAN interface (docs/icd.md section 2).
    /// Without it, a capture whose sidecar says candump is read as one.
    #[arg(long)]
    pub can: bool,
    /// CAN id base of the unit (base+0..3), hex or decimal.
    #[arg(long, default_value = "0x180", value_parser = parse_id)]
    pub id_base: u16,
    /// CAN: the unit's nominal sample rate, used to tell a gap of 256
    /// samples or more from a wrap of the 8-bit seq until the unit's own
    /// clock (id base+3) shows the interval.
    #[arg(long, default_value_t = 500.0)]
    pub sample_rate_hz: f64,
    /// Print one JSON object instead of text.
    #[arg(long)]
    pub json: bool,
}

/// `--id-base` refused.
#[derive(Debug, thiserror::Error)]
enum IdError {
    #[error("'{given}' is not an id: {source}")]
    NotANumber { given: String, source: std::num::ParseIntError },
    #[error("{0:#x} leaves no room for base+3 in 11-bit ids (max 0x7fc)")]
    TooHigh(u16),
}

fn parse_id(s: &str) -> Result<u16, IdError> {
    let v = match s.strip_prefix("0x").or_else(|| s.strip_prefix("0X")) {
        Some(h) => u16::from_str_radix(h, 16),
        None => s.parse(),
    }
    .map_err(|source| IdError::NotANumber { given: s.to_string(), source })?;
    if v > 0x7FC {
        return Err(IdError::TooHigh(v));
    }
    Ok(v)
}

/// The IMU clock span of a sample stream, unwrapping `t_us` (u32, wraps
/// every 71.6 minutes) sample to sample.
#[derive(Debug, Default, Clone, Copy)]
pub struct ClockSpan {
    first: Option<(u16, u32)>,
    last_t_us: u32,
    elapsed_us: u64,
    seq_steps: u64,
    last_seq: u16,
    samples: u64,
}

impl ClockSpan {
    pub fn push(&mut self, s: &Sample) {
        if self.first.is_none() {
            self.first = Some((s.seq, s.t_us));
        } else {
            self.elapsed_us += u64::from(s.t_us.wrapping_sub(self.last_t_us));
            self.seq_steps += u64::from(s.seq.wrapping_sub(self.last_seq));
        }
        self.last_t_us = s.t_us;
        self.last_seq = s.seq;
        self.samples += 1;
    }

    /// IMU time from the first sample to the last.
    pub fn duration_s(&self) -> f64 {
        self.elapsed_us as f64 / 1e6
    }

    /// The unit's sample rate: seq steps (received or lost) per second of IMU clock.
    pub fn sample_rate_hz(&self) -> Option<f64> {
        (self.elapsed_us > 0).then(|| self.seq_steps as f64 / self.duration_s())
    }

    /// Samples actually received per second of IMU clock.
    pub fn received_rate_hz(&self) -> Option<f64> {
        (self.elapsed_us > 0).then(|| (self.samples.saturating_sub(1)) as f64 / self.duration_s())
    }
}

#[derive(Debug, Serialize)]
struct Report {
    capture: String,
    format: CaptureFormat,
    input_bytes: u64,
    frames: u64,
    crc_errors: u64,
    len_errors: u64,
    lost_samples: u64,
    resyncs: u64,
    bytes_skipped: u64,
    /// Serial: good frames of other types. CAN: frames with other ids.
    other_frames: u64,
    /// CAN only: samples with a frame missing (dropped, counted in lost_samples).
    incomplete_samples: u64,
    /// CAN only: candump lines that could not be parsed (skipped).
    bad_lines: u64,
    duration_s: f64,
    sample_rate_hz: Option<f64>,
    received_rate_hz: Option<f64>,
    first_seq: Option<u16>,
    last_seq: Option<u16>,
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let path = &args.capture;
    let meta = CaptureMeta::load_for(path).ok().flatten();
    let can = args.can || meta.as_ref().is_some_and(|m| m.format == CaptureFormat::Candump);
    let report = if can { decode_can(&args)? } else { decode_serial(&args)? };
    if args.json {
        println!("{}", serde_json::to_string(&report)?);
    } else {
        print_text(&report);
    }
    Ok(ExitCode::SUCCESS)
}

fn decode_serial(args: &Args) -> anyhow::Result<Report> {
    let path = &args.capture;
    let mut reader = SerialCaptureReader::open(path)?;
    let mut span = ClockSpan::default();
    let mut first_seq = None;
    while let Some(s) = reader.next_sample()? {
        first_seq.get_or_insert(s.seq);
        span.push(&s);
    }
    let c = reader.counters();
    Ok(Report {
        capture: path.display().to_string(),
        format: CaptureFormat::Serial,
        input_bytes: reader.bytes_read(),
        frames: c.frames,
        crc_errors: c.crc_errors,
        len_errors: c.len_errors,
        lost_samples: c.lost_samples,
        resyncs: c.resyncs,
        bytes_skipped: c.bytes_skipped,
        other_frames: c.other_frames,
        incomplete_samples: 0,
        bad_lines: 0,
        duration_s: span.duration_s(),
        sample_rate_hz: span.sample_rate_hz(),
        received_rate_hz: span.received_rate_hz(),
        first_seq,
        last_seq: first_seq.map(|_| span.last_seq),
    })
}

fn decode_can(args: &Args) -> anyhow::Result<Report> {
    let path = &args.capture;
    if !(args.sample_rate_hz.is_finite() && (1.0..=4000.0).contains(&args.sample_rate_hz)) {
        anyhow::bail!("--sample-rate-hz {} is out of range: expected 1 to 4000 Hz", args.sample_rate_hz);
    }
    let mut reader = CandumpReader::open(path)?;
    let mut assembler = CanAssembler::new(args.id_base, args.sample_rate_hz);
    let mut span = ClockSpan::default();
    let mut first_seq = None;
    let mut on_sample = |s: Sample| {
        first_seq.get_or_insert(s.seq);
        span.push(&s);
    };
    while let Some(f) = reader.next_frame()? {
        assembler.push(&f, &mut on_sample);
    }
    assembler.finish(&mut on_sample);
    let c = assembler.counters();
    let st = reader.stats();
    Ok(Report {
        capture: path.display().to_string(),
        format: CaptureFormat::Candump,
        input_bytes: std::fs::metadata(path).map(|m| m.len()).unwrap_or(0),
        frames: c.frames,
        crc_errors: 0,
        len_errors: 0,
        lost_samples: c.lost_samples,
        resyncs: 0,
        bytes_skipped: 0,
        other_frames: c.ignored_frames,
        incomplete_samples: c.incomplete_samples,
        bad_lines: st.bad_lines,
        duration_s: span.duration_s(),
        sample_rate_hz: span.sample_rate_hz(),
        received_rate_hz: span.received_rate_hz(),
        first_seq,
        last_seq: first_seq.map(|_| span.last_seq),
    })
}

fn print_text(r: &Report) {
    let opt = |v: Option<f64>| v.map_or_else(|| "-".to_string(), |v| format!("{v:.3}"));
    println!("capture            {} ({:?}, {} bytes)", r.capture, r.format, r.input_bytes);
    println!("frames             {}", r.frames);
    if r.format == CaptureFormat::Serial {
        println!("crc_errors         {}", r.crc_errors);
        println!("len_errors         {}", r.len_errors);
        println!("resyncs            {}", r.resyncs);
        println!("bytes_skipped      {}", r.bytes_skipped);
        println!("other_frames       {}", r.other_frames);
    } else {
        println!("incomplete_samples {}", r.incomplete_samples);
        println!("ignored_frames     {}", r.other_frames);
        println!("bad_lines          {}", r.bad_lines);
    }
    println!("lost_samples       {}", r.lost_samples);
    println!("duration_s         {:.6}", r.duration_s);
    println!("sample_rate_hz     {}", opt(r.sample_rate_hz));
    println!("received_rate_hz   {}", opt(r.received_rate_hz));
    if let (Some(a), Some(b)) = (r.first_seq, r.last_seq) {
        println!("seq                {a} .. {b}");
    }
}
