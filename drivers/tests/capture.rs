//! Capture files: writer, sidecar, serial and candump readers.

use std::io::Cursor;

use station_drivers::imu::can::RxFrame;
use station_drivers::imu::capture::{
    detect_format, format_candump, parse_candump_line, sidecar_path, CandumpLine, CandumpReader, CaptureError,
    CaptureFormat, CaptureInterface, CaptureMeta, CaptureWriter, RawSink, SerialCaptureReader, UnitInfo,
};
use station_drivers::imu::frame::{encode_sample, FrameDecoder};
use station_drivers::imu::{status, Sample};

fn meta() -> CaptureMeta {
    CaptureMeta::new(
        UnitInfo { model: "RLG-IMU".into(), serial_number: "SN0042".into() },
        "ab12",
        CaptureInterface::Serial { device: "/dev/ttyUSB0".into(), baud: 921_600 },
    )
}

fn stream(n: u16) -> Vec<u8> {
    let mut b = Vec::new();
    for q in 0..n {
        let s = Sample {
            seq: q,
            t_us: u32::from(q) * 500,
            gyro_counts: [i32::from(q), -3, 7],
            accel_counts: [1, 2, 981],
            temp_centi_c: 2400,
            status: status::NOMINAL,
        };
        b.extend(encode_sample(&s));
        if q % 97 == 3 {
            b.extend_from_slice(&[0xAA, 0x55, 0x01, 0x22, 0x00]);
        }
    }
    b
}

#[test]
fn writer_keeps_exact_bytes_and_flushes_on_demand() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("run.bin");
    let bytes = stream(3000);
    let mut w = CaptureWriter::create(&path, meta()).unwrap();
    // The sidecar exists from the start, so a crash still leaves metadata.
    let side = CaptureMeta::load(&sidecar_path(&path)).unwrap();
    assert_eq!(side.unit.serial_number, "SN0042");
    assert_eq!(side.format, CaptureFormat::Serial);
    assert!(side.end_time.is_none());

    let (a, b) = bytes.split_at(1001);
    w.write(a).unwrap();
    // Buffered: nothing needs to be on disk yet; after flush, all of it is.
    w.flush().unwrap();
    assert_eq!(std::fs::read(&path).unwrap(), a);
    for chunk in b.chunks(333) {
        w.write_raw(chunk).unwrap();
    }
    w.set_extra("run_id", serde_json::json!(17));
    assert_eq!(w.bytes_written(), bytes.len() as u64);
    let done = w.finish().unwrap();
    assert_eq!(std::fs::read(&path).unwrap(), bytes);

    let side = CaptureMeta::load(&sidecar_path(&path)).unwrap();
    assert_eq!(side, done);
    assert_eq!(side.bytes, Some(bytes.len() as u64));
    assert_eq!(side.extra["run_id"], serde_json::json!(17));
    assert_eq!(side.config_digest, "ab12");
    assert!(side.end_time.is_some());
    // RFC 3339 UTC, as humantime writes it: 2026-12-13T14:00:00.123456Z.
    let t = &side.start_time;
    assert!(t.len() == 27 && t.as_bytes()[10] == b'T' && t.ends_with('Z'), "{t}");
    assert!(humantime::parse_rfc3339(t).is_ok(), "{t}");
    let text = std::fs::read_to_string(sidecar_path(&path)).unwrap();
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    assert_eq!(v["interface"]["kind"], "serial");
    assert_eq!(v["interface"]["device"], "/dev/ttyUSB0");
    assert_eq!(v["schema"], "station.capture/1");
}

#[test]
fn writer_never_overwrites_and_names_the_path() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("run.bin");
    std::fs::write(&path, b"old").unwrap();
    let err = CaptureWriter::create(&path, meta()).unwrap_err();
    assert!(matches!(err, CaptureError::Exists { .. }), "{err}");
    assert_eq!(std::fs::read(&path).unwrap(), b"old");

    let missing = dir.path().join("no/such/dir/run.bin");
    let err = CaptureWriter::create(&missing, meta()).unwrap_err();
    let msg = err.to_string();
    assert!(msg.contains("no/such/dir/run.bin") && msg.contains("capture.dir"), "{msg}");
}

#[test]
fn can_capture_is_candump_text() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("run.log");
    let m = CaptureMeta::new(
        UnitInfo { model: "RLG-IMU".into(), serial_number: "SN1".into() },
        "d",
        CaptureInterface::Can { interface: "can0".into(), id_base: 0x180 },
    );
    let mut w = CaptureWriter::create(&path, m).unwrap();
    let f1 = RxFrame::standard(1_700_000_000_000_001, 0x180, [9, 8, 7, 6, 5, 4, 3, 2]);
    let f2 = RxFrame {
        rx_time_us: 1_700_000_000_500_000,
        id: 0x1ABCDEF0,
        extended: true,
        len: 3,
        data: [1, 2, 3, 0, 0, 0, 0, 0],
    };
    w.write_can(&f1, "can0").unwrap();
    w.write_can(&f2, "can0").unwrap();
    w.finish().unwrap();
    let text = std::fs::read_to_string(&path).unwrap();
    assert_eq!(text, "(1700000000.000001) can0 180#0908070605040302\n(1700000000.500000) can0 1ABCDEF0#010203\n");
    assert_eq!(detect_format(&path).unwrap(), CaptureFormat::Candump);
    let frames: Vec<RxFrame> = CandumpReader::open(&path).unwrap().map(|f| f.unwrap()).collect();
    assert_eq!(frames, vec![f1, f2]);
}

#[test]
fn serial_reader_streams_what_the_decoder_gives() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("cat.bin");
    // A capture made outside the station: no sidecar.
    let mut bytes = stream(5000);
    bytes.extend_from_slice(&encode_sample(&Sample::default())[..17]);
    std::fs::write(&path, &bytes).unwrap();
    assert_eq!(detect_format(&path).unwrap(), CaptureFormat::Serial);
    let (want, want_counters) = FrameDecoder::decode_all(&bytes);
    let mut r = SerialCaptureReader::open(&path).unwrap();
    let got: Vec<Sample> = r.by_ref().map(|s| s.unwrap()).collect();
    assert_eq!(got.len(), 5000);
    assert_eq!(got, want);
    assert_eq!(r.counters(), want_counters);
    assert_eq!(r.counters().crc_errors, 52, "one false sync per injected header");
    assert_eq!(r.bytes_read(), bytes.len() as u64);
}

#[test]
fn serial_reader_reports_a_missing_file() {
    let err = SerialCaptureReader::open("/nonexistent/run.bin").err().unwrap();
    assert!(err.to_string().contains("/nonexistent/run.bin"), "{err}");
    let dir = tempfile::tempdir().unwrap();
    assert!(SerialCaptureReader::open(dir.path()).is_err(), "a directory is not a capture");
}

#[test]
fn candump_lines_table() {
    let good = [
        (
            "(1700000000.123456) can0 181#0102030405060708",
            1_700_000_000_123_456,
            0x181,
            false,
            vec![1, 2, 3, 4, 5, 6, 7, 8],
        ),
        ("  (1.5) vcan0 7FF#  ", 1_500_000, 0x7FF, false, vec![]),
        ("(0.000001) can1 00A#ff", 1, 0xA, false, vec![0xFF]),
        ("(12.123456789) can0 180#00", 12_123_456, 0x180, false, vec![0]),
        ("(1700000000.123456) can0 12345678#DEAD R", 1_700_000_000_123_456, 0x1234_5678, true, vec![0xDE, 0xAD]),
    ];
    for (line, t, id, ext, data) in good {
        match parse_candump_line(line) {
            CandumpLine::Frame(f) => {
                assert_eq!((f.rx_time_us, f.id, f.extended), (t, id, ext), "{line}");
                assert_eq!(f.payload(), &data[..], "{line}");
            }
            other => panic!("{line}: {other:?}"),
        }
    }
    for line in ["(1.0) can0 181#R", "(1.0) can0 181##1112233"] {
        assert_eq!(parse_candump_line(line), CandumpLine::Ignored, "{line}");
    }
    let bad = [
        "",
        "garbage",
        "1700000000.123456 can0 181#01",
        "(1700000000.123456 can0 181#01",
        "(abc.def) can0 181#01",
        "(1700000000) can0 181#01",
        "(1.0)",
        "(1.0) can0",
        "(1.0) can0 181",
        "(1.0) can0 800#01",
        "(1.0) can0 18#01#",
        "(1.0) can0 1811#01",
        "(1.0) can0 XYZ#01",
        "(1.0) can0 181#012",
        "(1.0) can0 181#0102030405060708090A",
        "(1.0) can0 181#zz",
        "(99999999999999999999.0) can0 181#01",
    ];
    for line in bad {
        assert!(matches!(parse_candump_line(line), CandumpLine::Bad(_)), "{line:?} should be bad");
    }
}

#[test]
fn candump_reader_skips_and_counts_bad_lines_with_numbers() {
    let mut log = Vec::new();
    let mut want = Vec::new();
    for i in 0..10i64 {
        let f = RxFrame::standard(1_700_000_000_000_000 + i * 2000, 0x180 + (i % 3) as u16, [i as u8; 8]);
        let mut s = String::new();
        format_candump(&f, "can0", &mut s);
        log.extend_from_slice(s.as_bytes());
        want.push(f);
        if i == 2 {
            log.extend_from_slice(b"this is not candump\n");
        }
        if i == 5 {
            log.extend_from_slice(b"\n(1.0) can0 181#R\n\xff\xfe binary\n");
        }
    }
    log.extend_from_slice(b"(1700000000.1) can0 181#0102"); // last line, no newline, truncated data: still valid
    let mut r = CandumpReader::new("t.log", Cursor::new(log));
    let got: Vec<RxFrame> = r.by_ref().map(|f| f.unwrap()).collect();
    assert_eq!(&got[..10], &want[..]);
    assert_eq!(got.len(), 11);
    assert_eq!(got[10].payload(), &[1, 2]);
    let st = r.stats();
    assert_eq!(st.frames, 11);
    assert_eq!(st.bad_lines, 2);
    assert_eq!(st.ignored_lines, 1);
    // Line numbers are 1-based, counting blank lines.
    let numbers: Vec<u64> = st.first_bad.iter().map(|(n, _)| *n).collect();
    assert_eq!(numbers, vec![4, 10]);
    assert_eq!(st.lines, 15);
}

/// A "candump log" with no newlines (`/dev/zero`, a binary file given by
/// mistake) is refused after 1 MiB, in bounded memory; a long bad line is
/// skipped and the good line after it still parses.
#[test]
fn candump_without_newlines_is_read_in_bounded_memory() {
    use std::io::{BufReader, Read};
    let endless = std::io::repeat(0).take(200_000_000);
    let mut r = CandumpReader::new("zero.log", BufReader::new(endless));
    let e = r.next_frame().unwrap_err().to_string();
    assert!(e.contains("not a candump log"), "{e}");
    assert!(r.next_frame().unwrap().is_none(), "ends after the error");

    let mut text = vec![b'y'; 10_000];
    text.extend_from_slice(b"\n(1700000000.000100) can0 180#0102030405060708\n");
    let mut r = CandumpReader::new("long.log", Cursor::new(text));
    let f = r.next_frame().unwrap().expect("the line after the long one");
    assert_eq!(f.id, 0x180);
    assert_eq!(r.stats().bad_lines, 1);
}
