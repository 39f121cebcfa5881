//! `minksort._native`: the thin pyo3 layer over the Rust crates.
//!
//! Bindings only: every function here converts arguments, calls a crate, and converts the
//! result (or the crate's error into a Python `ValueError`/`OSError`). No algorithm lives here.
//! One file per crate so that each binding reads next to the crate it wraps.

use pyo3::prelude::*;

mod eval;
mod geom;
mod net;
mod tracker;

#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    tracker::register(m)?;
    eval::register(m)?;
    geom::register(m)?;
    net::register(m)?;
    Ok(())
}
