//! The visual front end's features: image pyramid, FAST, ORB (orientation, steered BRIEF),
//! quadtree distribution, descriptor matching and the bag-of-words vocabulary.
//!
//! Implemented so far: the shared types ([`KeyPoint`], [`Descriptor`], [`hamming_distance`]),
//! ORB-SLAM2's extractor ([`OrbExtractor`]: [`pyramid`], [`fast`], [`quadtree`], [`orb`]), its
//! feature grid for window search ([`FeatureGrid`]), ORB-SLAM2's matcher building blocks
//! ([`matcher`]) and the bag-of-words vocabulary ([`vocabulary`]). [`simd`] runs the
//! extractor's hot loops with AVX2 when the CPU has it (runtime dispatch, no `unsafe`).

pub mod fast;
pub mod grid;
pub mod keypoint;
pub mod matcher;
pub mod orb;
pub mod pyramid;
pub mod quadtree;
pub mod simd;
pub mod vocabulary;

pub use grid::{FeatureGrid, GridBounds};
pub use keypoint::{hamming_distance, Descriptor, KeyPoint};
pub use orb::{OrbError, OrbExtractor, OrbParams};
pub use pyramid::{ImageError, ImageView};
