//! Capsule collision geometry (being written).
