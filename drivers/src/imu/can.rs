//! The IMU over CAN (ICD section 2): frames in, samples out.

/// One received classic CAN frame with its receive time.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct RxFrame {
    /// Receive time, microseconds (candump's clock: Unix time, or any
    /// monotonic origin for live sockets). Only differences are used.
    pub rx_time_us: i64,
    /// 11-bit id, or 29-bit when `extended`.
    pub id: u32,
    pub extended: bool,
    /// Data length, 0..=8.
    pub len: u8,
    pub data: [u8; 8],
}

impl RxFrame {
    /// A standard-id data frame of 8 bytes.
    pub fn standard(rx_time_us: i64, id: u16, data: [u8; 8]) -> Self {
        Self { rx_time_us, id: u32::from(id), extended: false, len: 8, data }
    }

    pub fn payload(&self) -> &[u8] {
        &self.data[..usize::from(self.len.min(8))]
    }
}
