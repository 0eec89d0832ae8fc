pub mod imu;
pub mod sim;
pub mod table;
