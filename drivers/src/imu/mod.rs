//! The IMU as the station sees it: decoded samples, the frame codecs of
//! both wires, and the serial / CAN sources and capture files that produce
//! them. Layers, bottom first: `sample`; the codecs `frame` (serial,
//! docs/icd.md section 1) and `can_frame` (CAN, section 2), no I/O; `capture` (the
//! capture files, section 3); `source` (what both live sources share);
//! `serial` and `can` (the live sources and CAN transports).

pub mod can;
pub mod can_frame;
pub mod capture;
pub mod frame;
pub mod sample;
pub mod serial;
pub mod source;

pub use frame::{encode_sample, DecodeCounters, FrameDecoder};
pub use sample::{status, Sample};
