//! The visual front end's features: image pyramid, FAST, ORB (orientation, steered BRIEF),
//! quadtree distribution, descriptor matching and the bag-of-words vocabulary.
//!
//! Not yet implemented: filled by the visual front-end issue.
