"""Cached trunk states: the stored states are the live forward pass's, a step from them is the live step,
only the line path of the last layers trains, and candidates carry it between runs."""

from __future__ import annotations

import pytest
import torch
from _train_helpers import N_LAYERS

from lightgluestick.cli import main
from lightgluestick_lab.train import Trainer, build_model
from lightgluestick_lab.train.candidate import candidate_weights, load_candidate, read_candidate
from lightgluestick_lab.train.config import load_config
from lightgluestick_lab.train.examples import collate
from lightgluestick_lab.train.loss import matcher_loss
from lightgluestick_lab.train.trunk import TrunkPairs, export_trunk, line_path_parameters, pair_example, trunk_fingerprint

pytestmark = pytest.mark.usefixtures("_one_thread")


def _live_states(model, data, start):
    """The states entering layer ``start`` captured by a hook during a full forward pass."""
    seen = {}
    mod = model.input_proj if start == 0 else model.transformers[start - 1]

    def hook(_m, inputs, output):
        seen.setdefault("out", []).append(output)

    h = mod.register_forward_hook(hook)
    try:
        with torch.no_grad():
            model(data)
    finally:
        h.remove()
    out = seen["out"]
    if start == 0:  # input_proj is called once per image (then masked)
        d0, d1 = out[0], out[1]
        return (d0.masked_fill(~data["keypoint_mask0"][..., None], 0), d1.masked_fill(~data["keypoint_mask1"][..., None], 0))
    return out[0]


@pytest.mark.parametrize("k", [1, 2, N_LAYERS])
def test_cached_states_equal_the_live_forward_pass(trunk_tiny, k):
    cfg = trunk_tiny["cfg"]
    model = build_model(cfg).eval()
    start = N_LAYERS - k
    ds = TrunkPairs(cfg.trunk_cache, start, 128, trunk_fingerprint(model, start))
    budgets = set()
    for p in range(len(ds)):
        item = ds[p]
        batch = pair_example(trunk_tiny["base"], p, cfg.max_keypoints_range, cfg.seed)
        live0, live1 = _live_states(model, batch, start)
        n0, n1 = live0.shape[1], live1.shape[1]
        assert torch.equal(item["keypoint_mask0"][:n0], batch["keypoint_mask0"][0])
        assert not item["keypoint_mask0"][n0:].any()
        torch.testing.assert_close(item["trunk_states0"][:n0], live0[0], rtol=0, atol=1e-5)
        torch.testing.assert_close(item["trunk_states1"][:n1], live1[0], rtol=0, atol=1e-5)
        budgets.add(int((batch["keypoint_mask0"][0] & (torch.arange(n0) >= batch["num_junctions0"][0])).sum()))
    assert len(budgets) > 1  # one budget per pair, not one for all


@pytest.mark.parametrize("k", [1, 2])
def test_step_from_cache_gives_the_live_loss_and_gradients(trunk_tiny, tmp_path, k):
    cfg = load_config(None, dict(trunk_tiny["values"], line_path_layers=k, output_dir=str(tmp_path / "run")))
    trainer = Trainer(cfg)
    start = N_LAYERS - k
    items = [trainer.train_set[0], trainer.train_set[3]]
    cached = collate(items)
    # live: the full model on the same budgeted pairs, deep supervision on the last k layers
    model = build_model(cfg).train()
    trainable = set(line_path_parameters(model, k))
    for n, prm in model.named_parameters():
        prm.requires_grad_(n in trainable)
    # the live batch: the two pairs at their budgets, padded to a common size like the cached batch
    singles = [pair_example(trunk_tiny["base"], p, cfg.max_keypoints_range, cfg.seed) for p in (0, 3)]
    live = {key: cached[key] for key in cached}
    live.pop("trunk_states0")
    live.pop("trunk_states1")
    for i in (0, 1):
        desc = torch.zeros_like(cached[f"descriptors{i}"])
        for b, s in enumerate(singles):
            n = s[f"descriptors{i}"].shape[1]
            desc[b, :n] = s[f"descriptors{i}"][0]
        live[f"descriptors{i}"] = desc
    pred = model(live, return_all_layers=True)
    pred = {key: (v[start:] if key.startswith("all_") else v) for key, v in pred.items()}
    ref = matcher_loss(pred, live, with_confidence=False)["total"].mean()
    ref.backward()
    ref_grads = {n: p.grad.clone() for n, p in model.named_parameters() if n in trainable}

    tm = trainer.model
    tm.zero_grad(set_to_none=True)
    out = trainer._forward(cached)
    assert len(out["all_log_assignment"]) == k
    loss = matcher_loss(out, cached, with_confidence=False)["total"].mean()
    loss.backward()
    torch.testing.assert_close(loss, ref, rtol=1e-4, atol=0)
    got = {n: p.grad for n, p in tm.named_parameters() if p.grad is not None}
    assert set(got) <= trainable and got
    for n, g in got.items():
        scale = ref_grads[n].abs().max().clamp(min=1e-12)
        assert float((g - ref_grads[n]).abs().max() / scale) < 1e-4, n


def test_only_the_line_path_of_the_last_layers_trains(trunk_tiny, tmp_path):
    cfg = load_config(None, dict(trunk_tiny["values"], line_path_layers=2, output_dir=str(tmp_path / "run"), max_steps=2,
                                 save_every=1))
    trainer = Trainer(cfg)
    before = {n: p.detach().clone() for n, p in trainer.model.state_dict().items()}
    trainer.fit()
    after = trainer.model.state_dict()
    names = set(line_path_parameters(trainer.model, 2))
    changed = {n for n in before if not torch.equal(before[n], after[n])}
    assert changed and changed <= names
    assert any(n.startswith("transformers.3.line_layer") for n in changed)
    for j in range(N_LAYERS - 2):  # the trunk's ALMP layers stay the identity, so inference skips them
        with torch.no_grad():
            assert trainer.model.transformers[j].line_layer.is_identity()
        assert not after[f"transformers.{j}.line_layer.ffn.3.weight"].any()
    assert (tmp_path / "run" / "last.pt").is_file()


def test_trunk_cache_resume_refusal_and_checks(trunk_tiny, tmp_path):
    cfg, base = trunk_tiny["cfg"], trunk_tiny["base"]
    model = build_model(cfg)
    out = tmp_path / "trunk"
    export_trunk(base, model, out, [1], cfg.max_keypoints_range, cfg.seed, progress=False)
    part = out / "part_00000.h5"
    stamp = part.stat().st_mtime_ns
    export_trunk(base, model, out, [1], cfg.max_keypoints_range, cfg.seed, progress=False)  # nothing to do
    assert part.stat().st_mtime_ns == stamp
    with pytest.raises(ValueError, match="other settings"):
        export_trunk(base, model, out, [2], cfg.max_keypoints_range, cfg.seed, progress=False)
    with pytest.raises(ValueError, match="holds states entering layers"):
        TrunkPairs(out, 1)
    with pytest.raises(ValueError, match="other trunk weights"):
        TrunkPairs(out, N_LAYERS - 1, 128, "0" * 16)
    part.unlink()
    with pytest.raises(ValueError, match="incomplete"):
        TrunkPairs(out, N_LAYERS - 1)
    export_trunk(base, model, out, [1], cfg.max_keypoints_range, cfg.seed, progress=False)  # redoes the part
    assert len(TrunkPairs(out, N_LAYERS - 1)) == len(base)
    with torch.no_grad():
        model.transformers[0].line_layer.ffn[-1].bias.fill_(0.1)
    with pytest.raises(ValueError, match="not the identity"):
        export_trunk(base, model, tmp_path / "t2", [1], None, 0, progress=False)
    sub = export_trunk(base, build_model(cfg), tmp_path / "t4", [1], cfg.max_keypoints_range, cfg.seed,
                       progress=False, n_pairs=3)
    assert len(TrunkPairs(sub, N_LAYERS - 1)) == 3
    # more pairs later: the part is redone with the new pairs; its states for the first pairs are the same
    first = TrunkPairs(sub, N_LAYERS - 1)[1]["trunk_states0"]
    export_trunk(base, build_model(cfg), sub, [1], cfg.max_keypoints_range, cfg.seed, progress=False, n_pairs=5)
    grown = TrunkPairs(sub, N_LAYERS - 1)
    assert len(grown) == 5 and torch.equal(grown[1]["trunk_states0"], first)
    # fewer pairs: the folder now says 2 (its one part is redone at that size)
    export_trunk(base, build_model(cfg), sub, [1], cfg.max_keypoints_range, cfg.seed, progress=False, n_pairs=2)
    assert len(TrunkPairs(sub, N_LAYERS - 1)) == 2
    with pytest.raises(ValueError, match="n_pairs"):
        export_trunk(base, build_model(cfg), tmp_path / "t5", [1], None, 0, progress=False, n_pairs=len(base) + 1)
    with pytest.raises(ValueError, match="splits"):
        export_trunk(base, build_model(cfg), tmp_path / "t3", [N_LAYERS + 1], None, 0, progress=False)


def test_candidate_round_trip_and_init_from(trunk_tiny, tmp_path):
    cfg = load_config(None, dict(trunk_tiny["values"], line_path_layers=2, output_dir=str(tmp_path / "run"), max_steps=2,
                                 save_every=2))
    trainer = Trainer(cfg)
    trainer.fit()
    cand = tmp_path / "cand.pth"
    assert main(["train", "candidate", "--from", str(tmp_path / "run" / "last.pt"), "--out", str(cand)]) == 0
    rec = read_candidate(cand)
    assert rec["line_path_layers"] == 2 and rec["meta"]["step"] == 2
    assert set(rec["params"]) == set(line_path_parameters(trainer.model, 2))
    assert all(t.dtype == torch.float16 for t in rec["params"].values())
    fresh = build_model(cfg)
    load_candidate(fresh, cand)
    sd, td = fresh.state_dict(), trainer.model.state_dict()
    for n in rec["params"]:
        torch.testing.assert_close(sd[n], td[n].half().float())
    # as a weights file: the init plus the candidate
    w = tmp_path / "w.pth"
    candidate_weights(cand, w)
    from lightgluestick.matching import LightGlueStick

    m = LightGlueStick(weights=str(w), input_dim=128, n_layers=N_LAYERS)
    for n in rec["params"]:
        torch.testing.assert_close(m.state_dict()[n], td[n].half().float())
    # a new run from it: its parameters at step 0, a warm-up from lr / warmup
    cfg2 = load_config(None, dict(trunk_tiny["values"], line_path_layers=2, output_dir=str(tmp_path / "run2"),
                                  init_from=str(cand), lr_warmup=4, max_steps=1))
    t2 = Trainer(cfg2)
    for n in rec["params"]:
        torch.testing.assert_close(t2.model.state_dict()[n], td[n].half().float())
    assert t2.optimizer.param_groups[0]["lr"] == pytest.approx(cfg2.lr / 4)
    # refusals
    bad = tmp_path / "bad.pth"
    torch.save({"format": "something"}, str(bad))
    with pytest.raises(ValueError, match="not a line-path candidate"):
        read_candidate(bad)
    rec2 = torch.load(str(cand), weights_only=True)
    name = next(iter(rec2["params"]))
    rec2["params"][name] = rec2["params"][name].clone().fill_(float("nan"))
    torch.save(rec2, str(bad))
    with pytest.raises(ValueError, match="not a finite"):
        read_candidate(bad)
    assert main(["train", "candidate", "--from", str(cand), "--out", str(cand)]) == 2
    # the command line: --init-from starts a run from the candidate; a missing file is refused before work
    import yaml

    recipe = tmp_path / "r.yaml"
    recipe.write_text(yaml.safe_dump(dict(trunk_tiny["values"], line_path_layers=2, max_steps=1,
                                          output_dir=str(tmp_path / "r3"))))
    assert main(["train", "fit", "--recipe", str(recipe), "--init-from", str(cand)]) == 0
    assert (tmp_path / "r3" / "last.pt").is_file()
    assert main(["train", "fit", "--recipe", str(recipe), "--init-from", str(tmp_path / "none.pth")]) == 2


def test_config_checks(trunk_tiny):
    with pytest.raises(ValueError, match="trunk_cache"):
        load_config(None, dict(trunk_tiny["values"], trunk_cache=None, line_path_layers=1))
    with pytest.raises(ValueError, match="trunk_splits"):
        load_config(None, dict(trunk_tiny["values"], trunk_splits=[]))
    with pytest.raises(ValueError, match="line_path_layers"):
        load_config(None, dict(trunk_tiny["values"], line_path_layers=-1))


def test_bench_line_path_prints_the_step_table(trunk_tiny, tmp_path, capsys):
    import yaml

    from lightgluestick_lab.bench.line_path import main as bench

    recipe = tmp_path / "r.yaml"
    recipe.write_text(yaml.safe_dump({k: v for k, v in trunk_tiny["values"].items()}))
    assert bench(["--recipe", str(recipe), "--ks", "1,2", "--batch", "2", "--repeats", "1"]) == 0
    out = capsys.readouterr().out
    rows = [r for r in out.splitlines() if r.startswith("| ")]
    assert rows[0].startswith("| training step | wall s") and len(rows) == 1 + 1 + 2  # head, peer, k = 1, 2
    assert "LightGlue frozen, live (peer)" in rows[1] and rows[1].endswith("| 1.00 |")
    assert "last 1 layer(s)" in rows[2] and "last 2 layer(s)" in rows[3]
    assert "CPU capability" in out and "load average" in out
    with pytest.raises(SystemExit):
        bench(["--recipe", str(recipe), "--ks", "7"])
