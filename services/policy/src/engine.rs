//! The policy on decoded values: initial noise, condition_film.onnx once,
//! the batched DDIM loop over denoiser.onnx, unnormalization. Synchronous;
//! the batcher's worker thread owns the engine (and so the ONNX sessions).

use cordvip_bundle::manifest::{JOINTS, names};
use cordvip_bundle::{Bundle, Graph, GraphRole, InputData, Manifest};
use cordvip_telemetry::{Metrics, StageTimer};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::ddim::Ddim;
use crate::error::PolicyError;

/// One item of a batch: a condition and its initial noise (both already
/// checked against the manifest's sizes).
#[derive(Debug, Clone, PartialEq)]
pub struct PredictInput {
    /// `condition_dim` values.
    pub condition: Vec<f32>,
    /// `horizon x 22` values, normalized action space.
    pub initial_noise: Vec<f32>,
}

pub struct PolicyEngine {
    manifest: Manifest,
    ddim: Ddim,
    condition_film: Graph,
    denoiser: Graph,
    metrics: Option<Metrics>,
}

/// `len` standard-normal floats from a ChaCha8 stream seeded with `seed`
/// (`ChaCha8Rng::seed_from_u64`), by the Box-Muller transform: each pair of
/// uniforms u1 in (0, 1], u2 in [0, 1) gives
/// `sqrt(-2 ln u1) * (cos 2 pi u2, sin 2 pi u2)`, computed in f64. Stable
/// across releases so a seed always gives the same actions; not the same
/// numbers as torch.randn.
pub fn seeded_noise(seed: u64, len: usize) -> Vec<f32> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut out = Vec::with_capacity(len + 1);
    while out.len() < len {
        let u1 = 1.0 - rng.random::<f64>();
        let u2 = rng.random::<f64>();
        let radius = (-2.0 * u1.ln()).sqrt();
        let angle = std::f64::consts::TAU * u2;
        out.push((radius * angle.cos()) as f32);
        out.push((radius * angle.sin()) as f32);
    }
    out.truncate(len);
    out
}

impl PolicyEngine {
    /// The graphs the policy runs, for [`Bundle::load_graphs`].
    pub const GRAPHS: [GraphRole; 2] = [GraphRole::ConditionFilm, GraphRole::Denoiser];

    /// Takes the bundle's condition_film and denoiser; the bundle must have
    /// been loaded with both ([`Self::GRAPHS`]).
    pub fn new(bundle: Bundle) -> Result<Self, PolicyError> {
        let missing =
            |graph: &str| PolicyError::Setup(format!("the bundle was loaded without its {graph}"));
        let condition_film = bundle
            .condition_film
            .ok_or_else(|| missing("condition_film"))?;
        let denoiser = bundle.denoiser.ok_or_else(|| missing("denoiser"))?;
        let ddim = Ddim::new(&bundle.manifest.scheduler)
            .map_err(|e| PolicyError::Setup(format!("scheduler: {e}")))?;
        Ok(Self {
            manifest: bundle.manifest,
            ddim,
            condition_film,
            denoiser,
            metrics: None,
        })
    }

    /// Times the DDIM loop and each denoiser call in `metrics` from now
    /// on; the batcher records queue depth and batch sizes there too.
    pub fn with_metrics(mut self, metrics: Metrics) -> Self {
        self.metrics = Some(metrics);
        self
    }

    pub fn metrics(&self) -> Option<&Metrics> {
        self.metrics.as_ref()
    }

    fn time(&self, stage: &str) -> Option<StageTimer> {
        self.metrics.as_ref().map(|m| m.stage(stage))
    }

    pub fn manifest(&self) -> &Manifest {
        &self.manifest
    }

    /// Values in one action prediction (`horizon x 22`).
    pub fn action_len(&self) -> usize {
        self.manifest.action.horizon * JOINTS
    }

    /// Runs condition_film and then the DDIM loop for every item at once,
    /// one denoiser call per timestep, and returns each item's unnormalized
    /// `horizon x 22` actions. Items are independent: the batch only shares
    /// the calls.
    pub fn predict(&mut self, items: &[PredictInput]) -> Result<Vec<Vec<f32>>, PolicyError> {
        let batch = items.len();
        if batch == 0 {
            return Ok(Vec::new());
        }
        let action_len = self.action_len();
        let condition_dim = self.manifest.condition_dim;
        let horizon = self.manifest.action.horizon;
        for (i, item) in items.iter().enumerate() {
            if item.condition.len() != condition_dim || item.initial_noise.len() != action_len {
                return Err(PolicyError::Setup(format!(
                    "batch item {i}: condition {} / noise {} values, the bundle needs {condition_dim} / {action_len}",
                    item.condition.len(),
                    item.initial_noise.len()
                )));
            }
        }
        let condition: Vec<f32> = items
            .iter()
            .flat_map(|i| i.condition.iter().copied())
            .collect();
        let mut sample: Vec<f32> = items
            .iter()
            .flat_map(|i| i.initial_noise.iter().copied())
            .collect();
        let film_condition = {
            let _span = tracing::info_span!("condition_film", batch).entered();
            let _timer = self.time("condition_film");
            let outputs = self.condition_film.run(
                batch,
                vec![(
                    names::CONDITION,
                    InputData::F32 {
                        shape: vec![batch, condition_dim],
                        values: condition,
                    },
                )],
            )?;
            outputs.into_iter().next().ok_or_else(|| {
                PolicyError::Setup("condition_film returned no film_condition".into())
            })?
        };
        let steps = self.ddim.timesteps().len();
        let _span = tracing::info_span!("ddim_loop", batch, steps).entered();
        let _timer = self.time("ddim_loop");
        for &t in self.ddim.timesteps() {
            let _step_span = tracing::info_span!("denoiser", batch, timestep = t).entered();
            let _step_timer = self.time("denoiser");
            let outputs = self.denoiser.run(
                batch,
                vec![
                    (
                        names::SAMPLE,
                        InputData::F32 {
                            shape: vec![batch, horizon, JOINTS],
                            values: sample.clone(),
                        },
                    ),
                    (
                        names::TIMESTEP,
                        InputData::I64 {
                            shape: vec![batch],
                            values: vec![t; batch],
                        },
                    ),
                    (
                        names::FILM_CONDITION,
                        InputData::F32 {
                            shape: film_condition.shape.clone(),
                            values: film_condition.values.clone(),
                        },
                    ),
                ],
            )?;
            // The graph checked the output's shape against the manifest.
            let prediction = outputs
                .into_iter()
                .next()
                .ok_or_else(|| PolicyError::Setup("the denoiser returned no prediction".into()))?;
            self.ddim.step(&prediction.values, t, &mut sample);
        }
        self.manifest
            .normalizer
            .joint_action
            .unnormalize(&mut sample);
        Ok(sample
            .chunks_exact(action_len)
            .map(<[f32]>::to_vec)
            .collect())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seeded_noise_is_reproducible_and_roughly_standard_normal() {
        let a = seeded_noise(7, 10_001);
        assert_eq!(a, seeded_noise(7, 10_001));
        assert_ne!(a[..8], seeded_noise(8, 8)[..]);
        let n = a.len() as f64;
        let mean = a.iter().map(|&v| f64::from(v)).sum::<f64>() / n;
        let var = a
            .iter()
            .map(|&v| (f64::from(v) - mean).powi(2))
            .sum::<f64>()
            / n;
        assert!(mean.abs() < 0.05, "mean {mean}");
        assert!((var - 1.0).abs() < 0.05, "variance {var}");
        assert!(a.iter().all(|v| v.is_finite()));
    }
}
