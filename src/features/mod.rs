//! The visual front end's features: image pyramid, FAST, ORB (orientation, steered BRIEF),
//! quadtree distribution, descriptor matching and the bag-of-words vocabulary.
//!
//! Implemented so far: the shared types ([`KeyPoint`], [`Descriptor`], [`hamming_distance`]).

pub mod keypoint;
pub mod matcher;
pub mod vocabulary;

pub use keypoint::{hamming_distance, Descriptor, KeyPoint};
