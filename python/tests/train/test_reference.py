import numpy as np
import torch

from cordvip.train.export import export_bundle
from cordvip.train.noise_scheduler import make_ddim_scheduler
from cordvip.train.reference import write_ddim_fixture, write_reference


def test_reference_fixture(policy_run, tmp_path):
    checkpoint = policy_run.out_dir / "checkpoint.pt"
    export_bundle(checkpoint, tmp_path / "bundle")
    fixture = write_reference(checkpoint, tmp_path / "bundle", tmp_path / "ref.json", seed=5)
    assert np.asarray(fixture["inputs"]["hand_point_cloud"]).shape == (4, 128, 3)
    assert np.asarray(fixture["inputs"]["joint_state"]).shape == (4, 22)
    assert np.asarray(fixture["initial_noise"]).shape == (12, 22)
    trajectory = np.asarray(fixture["action_trajectory"])
    assert trajectory.shape == (12, 22)
    np.testing.assert_array_equal(fixture["executed_actions"], trajectory[3:11])
    assert fixture["onnxruntime_max_abs_err"] < 1e-4
    # The same seed gives the same fixture.
    again = write_reference(checkpoint, tmp_path / "bundle", tmp_path / "again.json", seed=5)
    assert again["action_trajectory"] == fixture["action_trajectory"]


def test_ddim_fixture_replays_with_diffusers(tmp_path):
    fixture = write_ddim_fixture(tmp_path / "ddim.json", seed=0, cases=2)
    assert fixture["timesteps"] == [90, 80, 70, 60, 50, 40, 30, 20, 10, 0]
    assert len(fixture["alphas_cumprod"]) == 100
    assert fixture["final_alpha_cumprod"] == 1.0
    scheduler = make_ddim_scheduler()
    scheduler.set_timesteps(10)
    for case in fixture["cases"]:
        sample = torch.tensor([case["initial_sample"]], dtype=torch.float32)
        for step in case["steps"]:
            model_output = torch.tensor([step["model_output"]], dtype=torch.float32)
            sample = scheduler.step(model_output, step["timestep"], sample, eta=0.0).prev_sample
            np.testing.assert_array_equal(sample[0].numpy(), np.float32(step["prev_sample"]))
        # The last step (alpha_prev = 1) returns the clipped x0 prediction itself.
        last = case["steps"][-1]
        np.testing.assert_allclose(last["prev_sample"], np.clip(last["model_output"], -1, 1),
                                   atol=1e-6)  # fmt: skip
