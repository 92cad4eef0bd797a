//! The paper's prepared-dataset format: samples, split files, dataset folders, the registry
//! and summary statistics.

pub mod compare;
pub mod error;
pub mod folder;
pub mod points;
pub mod recorded;
pub mod registry;
pub mod sample;
pub mod stats;
pub mod tsv;

pub use error::DatasetError;
pub use folder::{Dataset, Meta, Origin, RecordedSource, Split, check, load_split};
pub use sample::{COLUMNS, N_POINTS, Sample, State};
pub use stats::DatasetInfo;
