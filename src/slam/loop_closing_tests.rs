//! Tests of the loop closer.
