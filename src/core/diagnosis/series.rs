//! One loop's recorded series as the diagnosis takes them. Reading them from a file is the shell's
//! job (stictiond-plant's `dataset`, on its one CSV reader); the core only works out the sample time.

use thiserror::Error;

/// One loop's recorded series.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct LoopData {
    /// Time, s.
    pub t: Vec<f64>,
    /// Setpoint.
    pub sp: Vec<f64>,
    /// Process variable.
    pub pv: Vec<f64>,
    /// Controller output.
    pub op: Vec<f64>,
    /// Sample time: the median step of `t`, s.
    pub sample_time: f64,
}

/// Why the sample time of a series cannot be worked out: fewer than two rows, or time does not
/// advance.
#[derive(Debug, Clone, PartialEq, Error)]
#[error("cannot work out the sample time: {0}")]
pub struct SampleTimeError(pub String);

impl LoopData {
    /// The series with their sample time, the median step of `t`.
    pub fn new(
        t: Vec<f64>,
        sp: Vec<f64>,
        pv: Vec<f64>,
        op: Vec<f64>,
    ) -> Result<LoopData, SampleTimeError> {
        if t.len() < 2 {
            return Err(SampleTimeError(format!("{} data rows", t.len())));
        }
        let mut steps: Vec<f64> = t.windows(2).map(|w| w[1] - w[0]).collect();
        steps.sort_by(|a, b| a.total_cmp(b));
        let h = steps[steps.len() / 2];
        if !(h > 0.0 && h.is_finite()) {
            return Err(SampleTimeError(format!("median time step is {h}")));
        }
        Ok(LoopData {
            t,
            sp,
            pv,
            op,
            sample_time: h,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sample_time_is_the_median_step() {
        let d = LoopData::new(
            vec![0.0, 10.0, 20.0, 40.0],
            vec![1.0; 4],
            vec![2.0; 4],
            vec![3.0; 4],
        )
        .unwrap();
        assert_eq!(d.sample_time, 10.0);
        let e = LoopData::new(vec![0.0], vec![1.0], vec![2.0], vec![3.0]).unwrap_err();
        assert_eq!(
            e.to_string(),
            "cannot work out the sample time: 1 data rows"
        );
        let e =
            LoopData::new(vec![0.0, 0.0], vec![1.0; 2], vec![2.0; 2], vec![3.0; 2]).unwrap_err();
        assert_eq!(
            e.to_string(),
            "cannot work out the sample time: median time step is 0"
        );
    }
}
