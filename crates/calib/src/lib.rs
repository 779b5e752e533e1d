//! Tracker workflows.
pub mod tracker;
