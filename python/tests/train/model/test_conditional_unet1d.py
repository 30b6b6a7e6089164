import pytest
import torch

from cordvip.train.config import ModelConfig, preset_configs
from cordvip.train.model.conditional_unet1d import ConditionalUnet1D


@pytest.mark.parametrize("horizon", [12, 16])
def test_shapes(horizon):
    unet = ConditionalUnet1D(22, 40, (16, 32, 64), kernel_size=5, groups=8, step_embed_dim=64)
    sample = torch.randn(3, horizon, 22)
    out = unet(sample, torch.tensor([0, 50, 99]), torch.randn(3, 40))
    assert out.shape == sample.shape
    # A scalar timestep broadcasts over the batch.
    assert unet(sample, torch.tensor(7), torch.randn(3, 40)).shape == sample.shape


def test_condition_changes_the_output():
    torch.manual_seed(0)
    unet = ConditionalUnet1D(22, 8, (16, 32, 64), kernel_size=5, groups=8, step_embed_dim=64)
    sample, t = torch.randn(1, 12, 22), torch.tensor([10])
    assert not torch.allclose(unet(sample, t, torch.zeros(1, 8)), unet(sample, t, torch.ones(1, 8)))


def test_horizon_must_survive_the_downsamplings():
    with pytest.raises(ValueError, match="divisible by 4"):
        ModelConfig(horizon=10, n_action_steps=4)


def parameter_count_millions(module: torch.nn.Module) -> float:
    return sum(p.numel() for p in module.parameters()) / 1e6


@pytest.mark.parametrize(("preset", "millions"), [("paper", 495.4), ("small", 34.1)])
def test_unet_parameter_counts(preset, millions):
    """The authors' 495 M (their sizes, 8768-d FiLM input) and the reduced variant's 34 M."""
    model, _ = preset_configs(preset, "train")
    condition_dim = model.n_obs_steps * (2 * model.pointnet_dim + 2 * model.state_embed_dim)
    with torch.device("meta"):  # no 2 GB allocation
        unet = ConditionalUnet1D(22, condition_dim, model.unet_down_dims, 5, 8, 64)
    assert parameter_count_millions(unet) == pytest.approx(millions, rel=0.01)


def test_film_condition_split_is_the_one_film_of_the_concatenated_condition():
    """denoise(film_condition(c)) is Linear(Mish(step ++ c)) in every block, as the authors'."""
    torch.manual_seed(1)
    unet = ConditionalUnet1D(22, 40, (16, 32, 64), kernel_size=5, groups=8, step_embed_dim=64)
    sample, t, condition = torch.randn(2, 12, 22), torch.tensor([3, 80]), torch.randn(2, 40)
    blocks = unet.residual_blocks()
    films = unet.film_condition(condition)
    assert films.shape == (2, sum(2 * b.out_channels for b in blocks))
    step_feature = unet.step_encoder(t)
    concatenated = torch.cat([step_feature, condition], dim=-1)
    first = blocks[0]
    dim = unet.step_embed_dim
    split = first.film_step(step_feature, dim) + first.film_condition(condition, dim)
    torch.testing.assert_close(split, first.film(concatenated), atol=1e-5, rtol=1e-5)
    # One film per residual block, in visiting order, so the whole call matches forward.
    torch.testing.assert_close(unet.denoise(sample, t, films), unet(sample, t, condition))
    # And the split is not vacuous: another condition gives another call.
    other = unet.film_condition(condition + 1)
    assert not torch.allclose(unet.denoise(sample, t, other), unet(sample, t, condition))


@pytest.mark.parametrize(("preset", "step_independent"), [("paper", 0.50), ("small", 0.54)])
def test_step_independent_film_weights_share(preset, step_independent):
    """Why condition_film is its own graph: its weights are this share of the U-Net's."""
    model, _ = preset_configs(preset, "train")
    condition_dim = model.n_obs_steps * (2 * model.pointnet_dim + 2 * model.state_embed_dim)
    with torch.device("meta"):
        unet = ConditionalUnet1D(22, condition_dim, model.unet_down_dims, 5, 8, 64)
    film_weights = sum(b.film[1].weight[:, 64:].numel() for b in unet.residual_blocks())
    share = film_weights / sum(p.numel() for p in unet.parameters())
    assert share == pytest.approx(step_independent, abs=0.01)
