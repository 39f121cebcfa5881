//! minksort (placeholder, filled in by its issue).
