//! minksort-geom (placeholder, filled in by its issue).
