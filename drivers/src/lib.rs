pub mod atomic;
pub mod imu;
pub mod sim;
pub mod table;
