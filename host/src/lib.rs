//! faultflow on the desktop.
pub mod reference;
