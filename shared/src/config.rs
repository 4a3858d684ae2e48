//! Config types: see `service.toml`.
