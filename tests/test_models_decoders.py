"""Decoders: valid Gaussian ranges, the chunked GRU decoder, maneuver one-hots."""

from __future__ import annotations

import pytest
import torch

from hltp.errors import ConfigError
from hltp.models.common import maneuver_onehots, mode_log_probs
from hltp.models.config import ModelConfig
from hltp.models.decoders import (
    GRUMultimodalDecoder,
    TransformerMultimodalDecoder,
    gaussian_params,
    sinusoidal_step_code,
)


@pytest.mark.parametrize("dtype", [torch.float32, torch.bfloat16])
def test_gaussian_params_stay_valid_for_extreme_raw_values(dtype):
    raw = torch.tensor(
        [[-1e4, 1e4, -1e4, 1e4, -1e4], [0.0, 0.0, 0.0, 0.0, 0.0], [3.0, -3.0, 80.0, -80.0, 1e4]]
    )
    out = gaussian_params(raw.to(dtype), output_scale=10.0, sigma_floor=1e-3, rho_limit=0.999)
    assert out.dtype == torch.float32
    assert torch.isfinite(out[:, 2:]).all()
    assert (out[:, 2:4] >= 1e-3).all()
    assert (out[:, 4].abs() <= 0.999).all()
    # raw 0: mu 0, sigma = 10 * log 2 + 0.001, rho 0 (hand-computed)
    sigma0 = 10 * 0.693147 + 1e-3
    assert out[1].tolist() == pytest.approx([0.0, 0.0, sigma0, sigma0, 0.0], rel=1e-4)
    assert out[2, :2].tolist() == pytest.approx([30.0, -30.0], rel=1e-2)


def test_maneuver_onehots_follow_the_mode_index():
    onehots = maneuver_onehots()
    for lat in range(3):
        for lon in range(3):
            row = onehots[lat * 3 + lon]
            assert row[:3].argmax() == lat and row[3:].argmax() == lon and row.sum() == 2


def test_mode_log_probs_hand_computed():
    lat = torch.log(torch.tensor([[0.5, 0.25, 0.25]]))
    lon = torch.log(torch.tensor([[0.1, 0.2, 0.7]]))
    probs = mode_log_probs(lat, lon).exp()[0]
    assert probs[1 * 3 + 2].item() == pytest.approx(0.25 * 0.7)
    assert probs[0].item() == pytest.approx(0.05)


def _gru_decoder(chunk: int, multimodal: bool = True) -> GRUMultimodalDecoder:
    torch.manual_seed(0)
    return GRUMultimodalDecoder(16, 8, 25, multimodal, 8, 12, 10.0, 1e-3, 0.999, chunk=chunk)


@pytest.mark.parametrize(("chunk", "recurrent"), [(1, 25), (5, 5), (7, 4), (25, 1)])
def test_chunked_gru_decoder_shapes(chunk, recurrent):
    decoder = _gru_decoder(chunk)
    assert decoder.mixing.shape == (6, recurrent, 8)
    assert decoder.output.out_features == 5 * chunk
    out = decoder(torch.randn(3, 8, 16))
    assert out.shape == (3, 9, 25, 5)


def test_chunked_gru_decoder_is_causal_in_its_recurrent_steps():
    decoder = _gru_decoder(5)
    features = torch.randn(2, 8, 16)
    with torch.no_grad():
        before = decoder(features)
        decoder.mixing[:, 1] += torch.randn(6, 8)  # the input of the second recurrent step
        after = decoder(features)
    assert torch.equal(after[:, :, :5], before[:, :, :5])  # first second: unchanged
    assert not torch.allclose(after[:, :, 5:10], before[:, :, 5:10])


@pytest.mark.parametrize("decoder_cls", ["gru", "transformer"])
def test_single_mode_decoders_have_one_mode_and_no_maneuver_input(decoder_cls):
    if decoder_cls == "gru":
        decoder = _gru_decoder(5, multimodal=False)
    else:
        decoder = TransformerMultimodalDecoder(16, 25, False, 1, 2, 32, 0.0, 10.0, 1e-3, 0.999)
    names = {n for n, _ in decoder.named_parameters()}
    assert not any("maneuver" in n for n in names)
    assert decoder(torch.randn(2, 8, 16)).shape == (2, 1, 25, 5)


def test_sinusoidal_step_code_hand_computed():
    code = sinusoidal_step_code(3, 4)
    # channel pair i has frequency 10000^(-2i/4): 1 and 0.01
    expected = torch.tensor(
        [
            [0.0, 1.0, 0.0, 1.0],
            [0.841471, 0.540302, 0.0099998, 0.99995],
            [0.909297, -0.416147, 0.0199987, 0.9998],
        ]
    )
    assert torch.allclose(code, expected, atol=1e-5)
    assert sinusoidal_step_code(25, 7).shape == (25, 7)  # odd widths: the last sine kept


def _step_spread(init: str) -> float:
    """How much an untrained transformer decoder's sigma outputs vary across its 25 steps,
    relative to their spread across scenes."""
    torch.manual_seed(0)
    decoder = TransformerMultimodalDecoder(
        32, 25, True, 2, 4, 64, 0.0, 10.0, 1e-3, 0.999, step_init=init
    )
    with torch.no_grad():
        sigma = decoder(torch.randn(64, 16, 32))[..., 2]  # (B, M, F)
    return float(sigma.std(dim=2).mean() / sigma.std(dim=0).mean())


def test_sinusoidal_step_init_tells_the_future_steps_apart():
    # with N(0, 0.02^2) step embeddings the 25 query tokens of a mode are nearly alike
    assert _step_spread("normal") < 0.1
    assert _step_spread("sinusoidal") > 0.3


def test_step_embedding_init_is_validated():
    with pytest.raises(ConfigError, match="step_embedding_init"):
        ModelConfig(kind="teacher", history_steps=16, step_embedding_init="zeros")  # type: ignore[arg-type]
