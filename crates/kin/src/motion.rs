//! Motion durations (being written).
