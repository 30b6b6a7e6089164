"""The authors' DDIM settings, shared by training, sampling, export and the fixtures."""

from __future__ import annotations

from typing import Any

from diffusers import DDIMScheduler

# Keys and values exactly as the bundle manifest's "scheduler" entry states them.
SCHEDULER_SETTINGS: dict[str, Any] = {
    "kind": "ddim",
    "num_train_timesteps": 100,
    "beta_schedule": "squaredcos_cap_v2",
    "beta_start": 0.0001,  # unused by the cosine schedule, kept for fidelity
    "beta_end": 0.02,
    "clip_sample": True,
    "clip_sample_range": 1.0,
    "set_alpha_to_one": True,
    "steps_offset": 0,
    "prediction_type": "sample",  # the network predicts the clean trajectory x0
    "num_inference_steps": 10,
    "eta": 0.0,
    # The sampler is current diffusers' DDIM, whose direction term uses the noise
    # implied by x0 (the published update). diffusers 0.11.1, the authors' pin,
    # used the raw model output there ("model_output"); a deviation, stated so
    # that the Rust sampler runs exactly the one the model was evaluated with.
    "ddim_direction": "predicted_epsilon",
}


def make_ddim_scheduler() -> DDIMScheduler:
    """diffusers' DDIMScheduler with the authors' settings and "leading" timestep spacing
    (diffusers 0.11.1's only behaviour: timesteps 90, 80, ..., 0 for 10 steps)."""
    s = SCHEDULER_SETTINGS
    return DDIMScheduler(
        num_train_timesteps=s["num_train_timesteps"],
        beta_start=s["beta_start"],
        beta_end=s["beta_end"],
        beta_schedule=s["beta_schedule"],
        clip_sample=s["clip_sample"],
        clip_sample_range=s["clip_sample_range"],
        set_alpha_to_one=s["set_alpha_to_one"],
        steps_offset=s["steps_offset"],
        prediction_type=s["prediction_type"],
        timestep_spacing="leading",
    )
