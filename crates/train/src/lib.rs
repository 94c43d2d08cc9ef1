pub mod config;
pub mod loss;
pub mod metrics;
pub mod optim;
pub mod trainer;
pub mod validator;
