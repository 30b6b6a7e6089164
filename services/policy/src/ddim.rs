//! The DDIM sampler of diffusers' `DDIMScheduler`, for the settings a
//! bundle's manifest states (CordViP: 100 train steps, squaredcos_cap_v2,
//! prediction_type sample, clip_sample, set_alpha_to_one, steps_offset 0,
//! 10 inference steps, eta 0).
//!
//! The arithmetic mirrors diffusers' float32 tensor arithmetic step by step
//! (betas in float64 then rounded to float32, `alphas_cumprod` accumulated in
//! float64 and rounded per step as torch's CPU cumprod does, float32 updates), so served samples agree with the
//! Python sampler to float32 rounding, not just approximately.
//!
//! One behaviour differs between diffusers versions, what multiplies the
//! "direction pointing to x_t"; the manifest's `scheduler.ddim_direction`
//! says which one the model was evaluated with.

use std::f64::consts::FRAC_PI_2;

use cordvip_bundle::manifest::{BetaSchedule, DdimDirection, PredictionType, SchedulerConfig};

/// diffusers caps each cosine-schedule beta here (`max_beta`).
const MAX_BETA: f64 = 0.999;
/// The cosine schedule's offset `s` (Nichol & Dhariwal 2021), and 1 + s
/// written as diffusers writes it (`1.008`, not `1.0 + 0.008`, which rounds
/// differently).
const COSINE_OFFSET: f64 = 0.008;
const ONE_PLUS_COSINE_OFFSET: f64 = 1.008;

/// A configured sampler: the schedule and the timesteps it visits.
#[derive(Debug, Clone, PartialEq)]
pub struct Ddim {
    alphas_cumprod: Vec<f32>,
    final_alpha_cumprod: f32,
    timesteps: Vec<i64>,
    step_ratio: i64,
    prediction_type: PredictionType,
    clip_range: Option<f32>,
    direction: DdimDirection,
}

/// Betas of `schedule` as diffusers builds them (float32).
pub fn betas(schedule: BetaSchedule, n: usize, beta_start: f64, beta_end: f64) -> Vec<f32> {
    match schedule {
        BetaSchedule::SquaredcosCapV2 => {
            let alpha_bar = |t: f64| {
                ((t + COSINE_OFFSET) / ONE_PLUS_COSINE_OFFSET * FRAC_PI_2)
                    .cos()
                    .powi(2)
            };
            (0..n)
                .map(|i| {
                    let t1 = i as f64 / n as f64;
                    let t2 = (i + 1) as f64 / n as f64;
                    (1.0 - alpha_bar(t2) / alpha_bar(t1)).min(MAX_BETA) as f32
                })
                .collect()
        }
        // torch.linspace in float32; computed here in float64 and rounded,
        // which can differ from torch in the last bit (CordViP does not use
        // these schedules).
        BetaSchedule::Linear => linspace(beta_start, beta_end, n)
            .map(|b| b as f32)
            .collect(),
        BetaSchedule::ScaledLinear => linspace(beta_start.sqrt(), beta_end.sqrt(), n)
            .map(|b| (b as f32) * (b as f32))
            .collect(),
    }
}

fn linspace(start: f64, end: f64, n: usize) -> impl Iterator<Item = f64> {
    let step = if n > 1 {
        (end - start) / (n - 1) as f64
    } else {
        0.0
    };
    (0..n).map(move |i| start + step * i as f64)
}

impl Ddim {
    /// The sampler for a manifest's (validated) scheduler section.
    pub fn new(config: &SchedulerConfig) -> Result<Self, String> {
        let n = config.num_train_timesteps;
        let steps = config.num_inference_steps;
        if n == 0 || steps == 0 || steps > n {
            return Err(format!(
                "num_inference_steps {steps} must be in 1..={n} (num_train_timesteps)"
            ));
        }
        if config.eta != 0.0 {
            return Err(format!("eta {} is not implemented (only 0)", config.eta));
        }
        let betas = betas(config.beta_schedule, n, config.beta_start, config.beta_end);
        // torch.cumprod over float32 alphas: on CPU torch accumulates in
        // float64 (its acc_type) and rounds each partial product to float32.
        let mut product = 1.0f64;
        let alphas_cumprod: Vec<f32> = betas
            .iter()
            .map(|b| {
                product *= f64::from(1.0f32 - b);
                product as f32
            })
            .collect();
        let final_alpha_cumprod = if config.set_alpha_to_one {
            1.0
        } else {
            alphas_cumprod[0]
        };
        // "leading" spacing: step_ratio = n // steps, timesteps descending.
        let step_ratio = (n / steps) as i64;
        let offset = config.steps_offset as i64;
        let timesteps: Vec<i64> = (0..steps as i64)
            .rev()
            .map(|i| i * step_ratio + offset)
            .collect();
        if let Some(&t) = timesteps.first()
            && t >= n as i64
        {
            return Err(format!("timestep {t} exceeds num_train_timesteps {n}"));
        }
        Ok(Self {
            alphas_cumprod,
            final_alpha_cumprod,
            timesteps,
            step_ratio,
            prediction_type: config.prediction_type,
            clip_range: config
                .clip_sample
                .then_some(config.clip_sample_range as f32),
            direction: config.ddim_direction,
        })
    }

    /// The timesteps the loop visits, in order (CordViP: 90, 80, ..., 0).
    pub fn timesteps(&self) -> &[i64] {
        &self.timesteps
    }

    pub fn alphas_cumprod(&self) -> &[f32] {
        &self.alphas_cumprod
    }

    pub fn direction(&self) -> DdimDirection {
        self.direction
    }

    fn alpha_cumprod(&self, timestep: i64) -> f32 {
        usize::try_from(timestep)
            .ok()
            .and_then(|t| self.alphas_cumprod.get(t).copied())
            .unwrap_or(self.final_alpha_cumprod)
    }

    /// One deterministic (eta 0) DDIM step: replaces `sample` (x_t) with
    /// x_{t - step_ratio} given the model's output at `timestep`. Both
    /// slices hold the same number of values (any batch, all at the same
    /// timestep). Returns nothing; `sample` is updated in place.
    pub fn step(&self, model_output: &[f32], timestep: i64, sample: &mut [f32]) {
        let alpha_t = self.alpha_cumprod(timestep);
        let alpha_prev = self.alpha_cumprod(timestep - self.step_ratio);
        let beta_t = 1.0 - alpha_t;
        let sqrt_alpha_t = alpha_t.sqrt();
        let sqrt_beta_t = beta_t.sqrt();
        let sqrt_alpha_prev = alpha_prev.sqrt();
        // eta 0: std_dev_t is 0, so the direction weight is sqrt(1 - a_prev).
        let direction_weight = (1.0 - alpha_prev).sqrt();
        for (x, &out) in sample.iter_mut().zip(model_output) {
            let predicted_x0 = match self.prediction_type {
                PredictionType::Sample => out,
                PredictionType::Epsilon => (*x - sqrt_beta_t * out) / sqrt_alpha_t,
            };
            let direction = match (self.direction, self.prediction_type) {
                (DdimDirection::ModelOutput, _) | (_, PredictionType::Epsilon) => out,
                (DdimDirection::PredictedEpsilon, PredictionType::Sample) => {
                    (*x - sqrt_alpha_t * predicted_x0) / sqrt_beta_t
                }
            };
            let x0 = match self.clip_range {
                Some(r) => predicted_x0.clamp(-r, r),
                None => predicted_x0,
            };
            *x = sqrt_alpha_prev * x0 + direction_weight * direction;
        }
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]

    use cordvip_bundle::manifest::SchedulerKind;

    use super::*;

    fn config(n: usize, steps: usize, prediction_type: PredictionType) -> SchedulerConfig {
        SchedulerConfig {
            kind: SchedulerKind::Ddim,
            num_train_timesteps: n,
            beta_schedule: BetaSchedule::SquaredcosCapV2,
            beta_start: 0.0001,
            beta_end: 0.02,
            clip_sample: true,
            clip_sample_range: 1.0,
            set_alpha_to_one: true,
            steps_offset: 0,
            prediction_type,
            num_inference_steps: steps,
            eta: 0.0,
            ddim_direction: DdimDirection::PredictedEpsilon,
        }
    }

    // Values below were worked out by hand (Python floats for the cosines,
    // rounded to float32 as diffusers does) for a 4-step schedule:
    // alpha_bar(t) = cos((t + 0.008) / 1.008 * pi / 2)^2,
    // beta_i = min(1 - alpha_bar((i+1)/4) / alpha_bar(i/4), 0.999).
    const ALPHAS_CUMPROD_4: [f32; 4] = [0.847_012_16, 0.493_843_6, 0.144_272_09, 0.000_144_270_23];

    #[test]
    fn cosine_schedule_matches_hand_values() {
        let ddim = Ddim::new(&config(4, 2, PredictionType::Sample)).unwrap();
        for (got, want) in ddim.alphas_cumprod().iter().zip(ALPHAS_CUMPROD_4) {
            assert!((got - want).abs() <= 1e-7, "{got} vs {want}");
        }
        // The last beta is capped at 0.999.
        let b = betas(BetaSchedule::SquaredcosCapV2, 4, 0.0, 0.0);
        assert_eq!(b[3], 0.999);
    }

    #[test]
    fn leading_timesteps_for_the_authors_setting() {
        let ddim = Ddim::new(&config(100, 10, PredictionType::Sample)).unwrap();
        assert_eq!(ddim.timesteps(), [90, 80, 70, 60, 50, 40, 30, 20, 10, 0]);
        let mut offset = config(100, 10, PredictionType::Sample);
        offset.steps_offset = 1;
        assert_eq!(Ddim::new(&offset).unwrap().timesteps()[0], 91);
        let mut bad = config(100, 10, PredictionType::Sample);
        bad.eta = 1.0;
        assert!(Ddim::new(&bad).is_err());
    }

    #[test]
    fn one_sample_prediction_step_by_hand() {
        // t = 2 -> prev 0 with 4 train steps and 2 inference steps.
        // sample [0.5, -2], model output (x0) [0.25, 3] -> clipped [0.25, 1].
        let cfg = config(4, 2, PredictionType::Sample);
        let expected = [
            (DdimDirection::ModelOutput, [0.327_867_3, 2.093_742_4]),
            (
                DdimDirection::PredictedEpsilon,
                [0.401_345_04, -0.407_124_1],
            ),
        ];
        for (direction, want) in expected {
            let cfg = SchedulerConfig {
                ddim_direction: direction,
                ..cfg.clone()
            };
            let ddim = Ddim::new(&cfg).unwrap();
            let mut sample = [0.5, -2.0];
            ddim.step(&[0.25, 3.0], 2, &mut sample);
            for (g, w) in sample.iter().zip(want) {
                assert!((g - w).abs() <= 1e-6, "{direction:?}: {g} vs {w}");
            }
        }
    }

    #[test]
    fn the_last_step_returns_the_clipped_x0() {
        // set_alpha_to_one: alpha_prev = 1 at t = 0, so x_prev = clip(x0).
        let ddim = Ddim::new(&config(100, 10, PredictionType::Sample)).unwrap();
        let mut sample = [0.3, -0.7, 2.0];
        ddim.step(&[0.5, -1.5, 0.9], 0, &mut sample);
        assert_eq!(sample, [0.5, -1.0, 0.9]);
    }

    #[test]
    fn an_exact_noise_prediction_recovers_the_next_marginal() {
        // x_t = sqrt(a_t) x0 + sqrt(1 - a_t) eps; a perfect epsilon model
        // gives x_prev = sqrt(a_prev) x0 + sqrt(1 - a_prev) eps.
        let ddim = Ddim::new(&config(100, 10, PredictionType::Epsilon)).unwrap();
        let (x0, eps) = ([0.2f32, -0.6], [1.3f32, -0.4]);
        let a = ddim.alphas_cumprod();
        let (t, prev) = (50usize, 40usize);
        let mut sample: Vec<f32> = x0
            .iter()
            .zip(eps)
            .map(|(x, e)| a[t].sqrt() * x + (1.0 - a[t]).sqrt() * e)
            .collect();
        ddim.step(&eps, t as i64, &mut sample);
        for ((s, x), e) in sample.iter().zip(x0).zip(eps) {
            let want = a[prev].sqrt() * x + (1.0 - a[prev]).sqrt() * e;
            assert!((s - want).abs() < 1e-5, "{s} vs {want}");
        }
    }
}
