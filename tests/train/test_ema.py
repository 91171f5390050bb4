"""The warmed-up EMA of the weights against a scalar loop reference."""

import pytest
import torch

from arfm.train.optim import EMA


def test_ema_follows_the_warmed_up_recursion():
    model = torch.nn.Linear(1, 1, bias=False)
    with torch.no_grad():
        model.weight.fill_(0.0)
    ema = EMA(model, decay=0.95)
    reference = 0.0
    for n in range(1, 200):
        with torch.no_grad():
            model.weight.fill_(float(n))
        ema.update(model, n)
        d = min(0.95, (1 + n) / (10 + n))
        reference = d * reference + (1 - d) * n
        assert ema.state_dict()["weight"].item() == pytest.approx(reference, rel=1e-5)
    # Warm-up: update 1 keeps only 2/11 of the average; the cap holds from n = 9/0.05 - 10 = 170.
    assert ema.decay_at(1) == pytest.approx(2 / 11)
    assert ema.decay_at(169) < 0.95 == ema.decay_at(171) == ema.decay_at(10_000)
    assert ema.decay_at(170) == pytest.approx(0.95)


@pytest.mark.parametrize("dtype", [torch.bfloat16, torch.float16])
def test_the_ema_of_16_bit_weights_is_kept_in_float32(dtype):
    """Weights that drift by 1e-3 a step: (1 - 0.999) of that is far below half a unit in the
    last place of a 16-bit weight near 1, so an average kept in the weights' dtype never moves."""
    model = torch.nn.Linear(4, 1, bias=False).to(dtype)
    with torch.no_grad():
        model.weight.fill_(1.0)
    ema = EMA(model, decay=0.999)
    reference = torch.ones(4, dtype=torch.float64)
    for n in range(1, 3001):
        with torch.no_grad():
            model.weight.fill_(1.0 + 1e-3 * n)  # rounded to the weights' dtype
        ema.update(model, n)
        d = ema.decay_at(n)
        reference = d * reference + (1 - d) * model.weight.detach().double().flatten()
    average = ema.state_dict()["weight"]
    assert average.dtype == torch.float32
    torch.testing.assert_close(average.double().flatten(), reference, rtol=1e-5, atol=0)
    assert float(average.mean()) > 3.0  # it followed the weights from 1 to 4
    # Written into the model (as a checkpoint's pretrained folder holds it), it is rounded.
    model.load_state_dict(ema.state_dict())
    assert model.weight.dtype == dtype
