//! `dlo`: a workbench for learning and testing quasi-static 3D models of cables (deformable
//! linear objects) held by two robot arms, after Kicki, Bidziński and Walas, "Learning
//! Quasi-Static 3D Models of Markerless Deformable Linear Objects for Bimanual Robotic
//! Manipulation".
//!
//! The library holds all the work; the `dlo` binary only parses arguments and calls it.

pub mod bench;
pub mod cli;
pub mod dataset;
pub mod eval;
pub mod experiment;
pub mod features;
pub mod fsutil;
pub mod geometry;
pub mod model;
pub mod plan;
pub mod progress;
pub mod record;
pub mod rng;
pub mod robot;
pub mod sim;
pub mod stats;
pub mod train;
pub mod tui;
