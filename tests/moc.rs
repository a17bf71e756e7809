//! Integration tests: moc (being written).
