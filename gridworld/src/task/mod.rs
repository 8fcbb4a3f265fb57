//! The person-following task.
