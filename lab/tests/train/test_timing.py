"""``python -m lightgluestick_lab.bench train --variants``: the timed phases are the training step."""

from __future__ import annotations

import pytest
import torch
from _train_helpers import _cfg

pytestmark = pytest.mark.usefixtures("_one_thread")


@pytest.mark.parametrize("over", [{}, {"distill_weight": 1.0}, {"lr_scaling": [[0, [r"\.self_attn\."]]]}])
def test_step_phases_make_the_same_update_as_train_step(tiny, tmp_path, over):
    from lightgluestick_lab.train.dataset import CachedPairs
    from lightgluestick_lab.train.examples import collate
    from lightgluestick_lab.train.loop import Trainer
    from lightgluestick_lab.train.timing import step_phases

    ds = CachedPairs(tiny["cfg"].train_cache)
    batch = collate([ds[0], ds[1]])
    a = Trainer(_cfg(tiny, tmp_path, lr=1e-3, lr_schedule="constant", **over))
    b = Trainer(_cfg(tiny, tmp_path, lr=1e-3, lr_schedule="constant", **over))
    assert all(torch.equal(p, q) for p, q in zip(a.model.parameters(), b.model.parameters(), strict=True))
    a.train_step(batch)
    ph = step_phases(b, b._prepare(batch))
    assert set(ph) == {"forward", "backward", "optimiser", "step"} and all(v > 0 for v in ph.values())
    assert all(torch.equal(p, q) for p, q in zip(a.model.parameters(), b.model.parameters(), strict=True))
    assert any(not torch.equal(p, q) for p, q in zip(a.model.parameters(), Trainer(_cfg(tiny, tmp_path)).model.parameters(), strict=True))
