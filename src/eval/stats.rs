//! Error statistics exactly as evo 1.38.1 reports them: rmse, mean, median (numpy's: the
//! mean of the two middle values for an even count), std (population, ddof = 0), min, max
//! and sse (sum of squared errors).

use serde::Serialize;

/// The seven statistics evo prints for an error series.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Statistics {
    /// Root mean square error, `sqrt(mean(e²))`.
    pub rmse: f64,
    /// Arithmetic mean.
    pub mean: f64,
    /// Median (mean of the two middle values for an even count).
    pub median: f64,
    /// Population standard deviation (ddof = 0).
    pub std: f64,
    /// Smallest error.
    pub min: f64,
    /// Largest error.
    pub max: f64,
    /// Sum of squared errors.
    pub sse: f64,
}

impl Statistics {
    /// Computes the statistics of an error series; `None` when it is empty.
    pub fn of(errors: &[f64]) -> Option<Statistics> {
        if errors.is_empty() {
            return None;
        }
        let n = errors.len() as f64;
        let sse: f64 = errors.iter().map(|e| e * e).sum();
        let mean = errors.iter().sum::<f64>() / n;
        let variance = errors.iter().map(|e| (e - mean) * (e - mean)).sum::<f64>() / n;
        let (min, max) = errors
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &e| {
                (lo.min(e), hi.max(e))
            });
        Some(Statistics {
            rmse: (sse / n).sqrt(),
            mean,
            median: median(errors),
            std: variance.sqrt(),
            min,
            max,
            sse,
        })
    }

    /// The statistics as `(name, value)` in evo's printing order (alphabetical).
    pub fn named(&self) -> [(&'static str, f64); 7] {
        [
            ("max", self.max),
            ("mean", self.mean),
            ("median", self.median),
            ("min", self.min),
            ("rmse", self.rmse),
            ("sse", self.sse),
            ("std", self.std),
        ]
    }
}

/// Writes statistics as the table of `evo_res --save_table`: a header `,max,mean,median,
/// min,rmse,sse,std` and one row per named result.
pub fn write_evo_res_table(
    path: &std::path::Path,
    rows: &[(&str, Statistics)],
) -> Result<(), super::EvalError> {
    super::formats::write_with(path, |out| {
        writeln!(out, ",max,mean,median,min,rmse,sse,std")?;
        for (name, stats) in rows {
            let values: Vec<String> = stats.named().iter().map(|(_, v)| v.to_string()).collect();
            writeln!(out, "{},{}", name.replace(',', ";"), values.join(","))?;
        }
        Ok(())
    })
}

/// numpy's median: the middle value, or the mean of the two middle values for an even
/// count. `NaN` for an empty slice.
pub fn median(values: &[f64]) -> f64 {
    if values.is_empty() {
        return f64::NAN;
    }
    let mut sorted = values.to_vec();
    sorted.sort_by(f64::total_cmp);
    let mid = sorted.len() / 2;
    if sorted.len() % 2 == 1 {
        sorted[mid]
    } else {
        (sorted[mid - 1] + sorted[mid]) / 2.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn median_of_odd_and_even_counts() {
        assert_eq!(median(&[3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(&[4.0, 1.0, 3.0, 2.0]), 2.5);
        assert_eq!(median(&[7.0]), 7.0);
        assert!(median(&[]).is_nan());
    }

    #[test]
    fn statistics_match_hand_computed_values() {
        let stats = Statistics::of(&[1.0, 2.0, 3.0, 6.0]).expect("non-empty");
        assert_eq!(stats.mean, 3.0);
        assert_eq!(stats.median, 2.5);
        assert_eq!(stats.sse, 50.0);
        assert_eq!(stats.rmse, 12.5f64.sqrt());
        // population variance: (4 + 1 + 0 + 9) / 4 = 3.5
        assert_eq!(stats.std, 3.5f64.sqrt());
        assert_eq!((stats.min, stats.max), (1.0, 6.0));
        assert!(Statistics::of(&[]).is_none());
    }

    #[test]
    fn evo_res_table_has_evo_columns() {
        let stats = Statistics::of(&[1.0, 3.0]).expect("non-empty");
        let path = std::env::temp_dir().join(format!("slamopt_res_{}.csv", std::process::id()));
        write_evo_res_table(&path, &[("run,1", stats)]).expect("written");
        let text = std::fs::read_to_string(&path).expect("readable");
        std::fs::remove_file(&path).ok();
        assert_eq!(
            text,
            ",max,mean,median,min,rmse,sse,std\nrun;1,3,2,2,1,2.23606797749979,10,1\n"
        );
    }
}
