pub mod detect;
pub mod robot;
