//! The calling pattern ORB-SLAM2 uses for its incremental RANSACs (PnP in relocalisation,
//! Sim3 in loop closing): run a few iterations per call until a model is found or the RANSAC
//! says it is exhausted.

/// Calls `step` — one batch of RANSAC iterations returning `(model if found, exhausted)` —
/// until it yields a model (`Some`) or reports exhaustion without one (`None`).
pub fn iterate_until_found<T>(mut step: impl FnMut() -> (Option<T>, bool)) -> Option<T> {
    loop {
        let (found, exhausted) = step();
        if found.is_some() || exhausted {
            return found;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stops_at_the_first_model_or_at_exhaustion() {
        let mut calls = 0;
        let found = iterate_until_found(|| {
            calls += 1;
            ((calls == 3).then_some(calls), false)
        });
        assert_eq!((found, calls), (Some(3), 3));
        let mut calls = 0;
        let none: Option<u32> = iterate_until_found(|| {
            calls += 1;
            (None, calls == 4)
        });
        assert_eq!((none, calls), (None, 4));
    }
}
