//! Normalised actions. The networks, the planner and the replay buffer work in a ∈ [−1, 1]^m; the
//! env takes `centre + half ∘ a`, where `centre` and `half` are the midpoint and half-width of its
//! action box. This is the one place that maps between the two.

/// An action box as its centre and half-widths.
#[derive(Debug, Clone, PartialEq)]
pub struct ActionScale {
    /// Midpoint of each dimension, env units.
    pub centre: Vec<f64>,
    /// Half-width of each dimension, env units.
    pub half: Vec<f64>,
}

impl ActionScale {
    /// The scale of the box `low`, `high` (env units, the spec's action bounds).
    pub fn new(low: &[f64], high: &[f64]) -> Self {
        Self {
            centre: low.iter().zip(high).map(|(l, h)| (l + h) / 2.0).collect(),
            half: low.iter().zip(high).map(|(l, h)| (h - l) / 2.0).collect(),
        }
    }

    /// [`ActionScale::new`] after checking that the box has `m` dimensions, each finite with
    /// `low < high`; the error says which dimension is not.
    pub fn checked(low: &[f64], high: &[f64], m: usize) -> Result<Self, String> {
        if low.len() != m || high.len() != m {
            return Err(format!("{} lower and {} upper bounds for {m}-dimensional actions", low.len(), high.len()));
        }
        if let Some(i) = (0..m).find(|&i| !(low[i].is_finite() && high[i].is_finite() && low[i] < high[i])) {
            return Err(format!("dimension {i} has low {} and high {}", low[i], high[i]));
        }
        Ok(Self::new(low, high))
    }

    /// The box [−1, 1]^n itself: env units are normalised units.
    pub fn unit(n: usize) -> Self {
        Self { centre: vec![0.0; n], half: vec![1.0; n] }
    }

    /// Dimensions.
    pub fn len(&self) -> usize {
        self.centre.len()
    }

    /// Whether the box has no dimensions.
    pub fn is_empty(&self) -> bool {
        self.centre.is_empty()
    }

    /// Env units of dimension `i` of a normalised action.
    pub fn env_at(&self, i: usize, a: f64) -> f64 {
        self.centre[i] + self.half[i] * a
    }

    /// Env units of a normalised action: `centre + half ∘ a`.
    pub fn to_env(&self, a: &[f32]) -> Vec<f64> {
        a.iter().enumerate().map(|(i, &a)| self.env_at(i, a as f64)).collect()
    }

    /// The normalised action of an env-unit one: `(x − centre) / half`.
    pub fn normalise(&self, x: &[f64]) -> Vec<f32> {
        x.iter().zip(&self.centre).zip(&self.half).map(|((x, c), h)| ((x - c) / h) as f32).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn env_units_and_normalised_units_map_both_ways() {
        // The box [−0.2, 0.6] × [0, 10]: centre (0.2, 5), half (0.4, 5), worked by hand.
        let s = ActionScale::new(&[-0.2, 0.0], &[0.6, 10.0]);
        let close = |a: &[f64], b: &[f64]| a.iter().zip(b).all(|(a, b)| (a - b).abs() < 1e-12);
        assert!(close(&s.centre, &[0.2, 5.0]) && close(&s.half, &[0.4, 5.0]), "{s:?}");
        let env = s.to_env(&[-1.0, 0.5]);
        assert!((env[0] + 0.2).abs() < 1e-7 && (env[1] - 7.5).abs() < 1e-6, "{env:?}");
        assert_eq!(s.normalise(&[0.6, 0.0]), vec![1.0, -1.0]);
        assert_eq!(ActionScale::unit(2).to_env(&[0.25, -1.0]), vec![0.25, -1.0]);
    }

    #[test]
    fn a_box_that_is_not_finite_or_not_ordered_is_refused_with_its_dimension() {
        assert!(ActionScale::checked(&[0.0], &[1.0], 1).is_ok());
        assert_eq!(ActionScale::checked(&[0.0, 1.0], &[1.0, 1.0], 2).unwrap_err(), "dimension 1 has low 1 and high 1");
        assert!(ActionScale::checked(&[0.0], &[f64::INFINITY], 1).unwrap_err().contains("dimension 0"));
        assert!(ActionScale::checked(&[0.0], &[1.0], 2).unwrap_err().contains("2-dimensional"));
    }
}
