//! minksort-net (placeholder, filled in by its issue).
