pub mod augment;
pub mod formats;
pub mod model;
pub mod pose;
pub mod take;
