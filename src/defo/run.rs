//! optical-flow-defo over files.
