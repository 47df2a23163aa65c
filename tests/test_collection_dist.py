"""``match-pairs`` sharded over torchrun ranks: the merged output is the same for K = 1
and K = 2, a resumed sharded run skips what is done, and a failing or vanished rank is reported by the
others within the timeout instead of leaving them waiting.

Small settings (four entry-P10 views at 240 px, 64 keypoints, 30 lines) and one torch thread per process, so
that float rounding cannot depend on the thread count."""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
import torch

h5py = pytest.importorskip("h5py")

from lightgluestick.collection import Entry, H5Store, extract_features, match_pairs, names_to_pair  # noqa: E402  (after importorskip)
from lightgluestick.collection.distributed import RankInfo, rank_device, rank_from_env, shard, threads_per_rank  # noqa: E402  (after importorskip)
from lightgluestick.collection.store import parts_dir  # noqa: E402  (after importorskip)

REPO = Path(__file__).resolve().parents[1]
OPTS = dict(max_keypoints=64, max_lines=30, resize=240, device="cpu")


@pytest.fixture(autouse=True)
def one_thread():
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.fixture(scope="module")
def features(data_dir, tmp_path_factory):
    root = data_dir / "line_images" / "images"
    names = sorted(p.name for p in root.glob("*_entry-P10_*.jpg"))[:4]
    if len(names) < 4:
        pytest.skip("entry-P10 images not found")
    d = tmp_path_factory.mktemp("dist_features")
    (d / "list.txt").write_text("\n".join(names) + "\n")
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    extract_features(root, d / "features.h5", image_list=d / "list.txt", num_workers=0, progress=False, **OPTS)
    torch.set_num_threads(n)
    return d / "features.h5", names


def _env(**extra):
    env = {k: v for k, v in os.environ.items() if k not in ("RANK", "WORLD_SIZE", "LOCAL_RANK", "MASTER_ADDR",
                                                            "MASTER_PORT", "LIGHTGLUESTICK_DEBUG")}
    env.update(OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    env.update(extra)
    return env


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _read_all(path):
    """Every dataset (bytes + dtype + shape), every group's and the file's attributes."""
    data, attrs = {}, {}
    with h5py.File(path, "r") as f:
        def visit(name, obj):
            if isinstance(obj, h5py.Dataset):
                data[name] = obj[()]
            attrs[name] = {k: obj.attrs[k] for k in obj.attrs}
        f.visititems(visit)
        attrs["/"] = {k: f.attrs[k] for k in f.attrs}
    return data, attrs


def _assert_identical(a, b):
    da, aa = _read_all(a)
    db, ab = _read_all(b)
    assert sorted(da) == sorted(db) and sorted(aa) == sorted(ab)
    for k in da:
        assert da[k].dtype == db[k].dtype and da[k].shape == db[k].shape, k
        assert da[k].tobytes() == db[k].tobytes(), f"{k} differs"
    for k in aa:
        assert sorted(aa[k]) == sorted(ab[k]), k
        for n in aa[k]:
            np.testing.assert_array_equal(aa[k][n], ab[k][n], err_msg=f"{k} attribute {n}")
    return da


# ---- the pieces -----------------------------------------------------------------------------------

def test_rank_from_torchrun_variables():
    assert rank_from_env({}) == RankInfo(0, 1, 0) and not rank_from_env({}).distributed
    assert rank_from_env({"WORLD_SIZE": "1", "RANK": "0"}) == RankInfo()  # torchrun --nproc_per_node=1
    env = {"WORLD_SIZE": "4", "RANK": "3", "LOCAL_RANK": "1", "MASTER_ADDR": "h", "MASTER_PORT": "1"}
    assert rank_from_env(env) == RankInfo(3, 4, 1) and str(rank_from_env(env)) == "rank 3 of 4"
    for bad, needle in [(dict(env, RANK="4"), "outside"), (dict(env, RANK="x"), "RANK='x' is not an integer"),
                        ({k: v for k, v in env.items() if k != "RANK"}, "RANK is not"),
                        ({k: v for k, v in env.items() if k != "MASTER_PORT"}, "MASTER_PORT is not"),
                        (dict(env, WORLD_SIZE="0"), "WORLD_SIZE=0")]:
        with pytest.raises(ValueError, match=needle):
            rank_from_env(bad)


def test_rank_device_threads_and_shards():
    two = RankInfo(1, 2, 1)
    assert rank_device("cpu", two) == "cpu" and rank_device("cuda:0", two) == "cuda:0"
    assert rank_device("cuda", two) == "cuda:1" and rank_device("cuda", RankInfo()) == "cuda"
    assert rank_device(None, two) == ("cuda:1" if torch.cuda.is_available() else "cpu")
    assert threads_per_rank(2, 3) == 3 and threads_per_rank(10 ** 6) == 1
    assert threads_per_rank(1) == len(os.sched_getaffinity(0))
    with pytest.raises(ValueError, match="threads"):
        threads_per_rank(2, 0)
    items = list(range(7))
    assert shard(items, 2, RankInfo(0, 2, 0)) == [(0, [0, 1]), (2, [4, 5])]
    assert shard(items, 2, RankInfo(1, 2, 1)) == [(1, [2, 3]), (3, [6])]
    assert shard(items, 3, RankInfo()) == [(0, [0, 1, 2]), (1, [3, 4, 5]), (2, [6])]
    # every item exactly once, whatever K
    for k in (1, 2, 3, 5):
        got = sorted(x for r in range(k) for _, b in shard(items, 2, RankInfo(r, k, r)) for x in b)
        assert got == items


def test_store_parts_at_given_indices_merge_in_index_order(tmp_path):
    out = tmp_path / "m.h5"
    s0 = H5Store(out, "fmt", {"a": 1}, marker="matches0")
    writer = H5Store(out, "fmt", {"a": 1}, marker="matches0", scan=False)  # a second rank
    assert writer.entries == {} and not parts_dir(out).exists()
    e = lambda v: Entry(datasets={"matches0": np.full(2, v, np.int32)})  # noqa: E731
    writer.write({"x/y": e(2)}, index=5)
    s0.write({"x/y": e(1)}, index=3)
    s0.write({"z/w": e(3)}, index=4)
    assert sorted(p.name for p in parts_dir(out).iterdir()) == ["part_0000003.h5", "part_0000004.h5",
                                                               "part_0000005.h5"]
    assert H5Store(out, "fmt", {"a": 1}, marker="matches0").next_index == 6
    with pytest.raises(ValueError, match="part index"):
        s0.write({"q/r": e(0)}, index=-1)
    s0.finish()
    data, _ = _read_all(out)
    assert {k: int(v[0]) for k, v in data.items()} == {"x/y/matches0": 2, "z/w/matches0": 3}  # part 5 wins


# ---- real runs ------------------------------------------------------------------------------------

@pytest.mark.slow
def test_torchrun_two_ranks_equals_one_rank_and_resumes(features, tmp_path):
    """The same resumed state (one pair in the output, one in a part left by a killed run) completed by one
    process and by ``torchrun --nproc_per_node=2``: the same file, bitwise (groups, datasets, attributes)."""
    path, names = features
    pairs = [(a, b) for i, a in enumerate(names) for b in names[i + 1:]]  # "exhaustive": 6 pairs
    one, two = tmp_path / "one.h5", tmp_path / "two.h5"
    match_pairs(path, pairs[:1], one, batch_size=1, device="cpu", progress=False)
    with h5py.File(one, "r") as f:
        fmt, cfg = f.attrs["format"], f.attrs["config"]
    import json

    # a part of an interrupted run: pair 3, with recognisable values and the fingerprints of its features
    from lightgluestick.collection import FeaturesFile

    with FeaturesFile(path) as ff:
        prints = {"fingerprint0": ff.fingerprint(pairs[3][0]), "fingerprint1": ff.fingerprint(pairs[3][1])}
    left = {names_to_pair(*pairs[3]): Entry(datasets={"matches0": np.arange(5, dtype=np.int32)},
                                            attrs={"name0": pairs[3][0], "name1": pairs[3][1], **prints})}
    H5Store(one, fmt, json.loads(cfg), marker="matches0").write(left)
    shutil.copyfile(one, two)
    shutil.copytree(parts_dir(one), parts_dir(two))

    rep = match_pairs(path, "exhaustive", one, batch_size=2, device="cpu", threads=1, progress=False)
    assert rep.already == [pairs[0], pairs[3]] and rep.matched == [pairs[1], pairs[2], pairs[4], pairs[5]]

    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node=2", "--standalone",
           "-m", "lightgluestick", "match-pairs", "--features", str(path), "--pairs", "exhaustive",
           "--out", str(two), "--device", "cpu", "--batch-size", "2", "--threads", "1", "--timeout", "120"]
    r = subprocess.run(cmd, env=_env(), capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    said = [line for line in r.stdout.splitlines() if line.startswith("matched")]
    assert len(said) == 1 and "matched 4 pair(s)" in said[0] and "2 already in the file" in said[0], r.stdout
    assert not parts_dir(two).exists()
    data = _assert_identical(one, two)
    assert sorted(k.rsplit("/", 1)[0] for k in data if k.endswith("/matches0")) == sorted(
        names_to_pair(a, b) for a, b in pairs)
    np.testing.assert_array_equal(data[names_to_pair(*pairs[3]) + "/matches0"], np.arange(5))  # taken as done
    assert (data[names_to_pair(*pairs[1]) + "/matches0"] > -1).sum() > 5  # real matches


_RANK_SCRIPT = textwrap.dedent("""
    import os, sys
    import torch
    from lightgluestick.collection import match_pairs

    class Matcher(torch.nn.Module):  # no weights needed: every node unmatched, or a failure on rank 1
        def __init__(self, mode):
            super().__init__()
            self.w = torch.nn.Parameter(torch.zeros(1))
            self.mode, self.calls = mode, 0

        def forward(self, data):
            self.calls += 1
            if os.environ.get("RANK") == "1" and self.calls == 2:
                if self.mode == "raise":
                    raise RuntimeError("injected failure")
                if self.mode == "die":
                    os._exit(7)
            n = data["keypoints0"].shape[1]
            return {"matches0": torch.full((1, n), -1), "matching_scores0": torch.zeros(1, n)}

    features, out, mode = sys.argv[1:4]
    try:
        rep = match_pairs(features, "exhaustive", out, batch_size=1, matcher=Matcher(mode), device="cpu",
                          threads=1, timeout_s=float(sys.argv[4]), progress=False)
    except Exception as exc:
        print(f"{type(exc).__name__}: {exc}")
        sys.exit(3)
    print(f"ok {len(rep.matched)}")
""")


def _two_ranks(script, args, timeout):
    port = _free_port()
    procs = [subprocess.Popen([sys.executable, str(script)] + args, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True, env=_env(RANK=str(r), LOCAL_RANK=str(r), WORLD_SIZE="2",
                                                  MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port)))
             for r in (0, 1)]
    outs = [p.communicate(timeout=timeout) for p in procs]
    return [(p.returncode, o.strip().splitlines()[-1] if o.strip() else "", e) for p, (o, e) in zip(procs, outs, strict=True)]


@pytest.mark.slow
def test_a_failing_rank_is_reported_by_the_other_and_the_rerun_resumes(features, tmp_path):
    """Rank 1 fails at its second pair, by an exception and then by vanishing: rank 0 stops with a message
    naming rank 1 well within the timeout; nothing is merged, the finished pairs stay in the parts, and a
    single-process rerun matches only the rest."""
    path, names = features
    script = tmp_path / "rank.py"
    script.write_text(_RANK_SCRIPT)
    for mode in ("raise", "die"):
        out = tmp_path / f"{mode}.h5"
        t0 = time.monotonic()
        (rc0, last0, err0), (rc1, last1, err1) = _two_ranks(script, [str(path), str(out), mode, "150"], timeout=300)
        # well under the 150 s timeout (about 15 s here, mostly importing torch): the failure is passed on,
        # or the peer's loss seen, at once
        assert time.monotonic() - t0 < 120
        if mode == "raise":
            assert rc1 == 3 and last1 == "RuntimeError: injected failure", err1[-2000:]
            assert rc0 == 3 and last0.startswith("RankFailure: rank 1 of 2 failed while matching") and \
                "injected failure" in last0, (last0, err0[-2000:])
        else:
            assert rc1 == 7
            assert rc0 == 3 and last0.startswith("RankFailure: rank 0 of 2: lost the other ranks"), (last0, err0[-2000:])
        assert not out.exists()
        stored = sorted(p.name for p in parts_dir(out).iterdir())
        # 6 pairs at B = 1: rank 0 did batches 0, 2, 4; rank 1 did batch 1 and failed on batch 3
        assert stored == ["part_0000000.h5", "part_0000001.h5", "part_0000002.h5", "part_0000004.h5"], stored
    r = subprocess.run([sys.executable, str(script), str(path), str(tmp_path / "raise.h5"), "ok", "60"], env=_env(),
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and r.stdout.strip().splitlines()[-1] == "ok 2", r.stdout + r.stderr[-2000:]
    assert not parts_dir(tmp_path / "raise.h5").exists()
    with h5py.File(tmp_path / "raise.h5", "r") as f:
        assert sum(1 for a in f for _ in f[a]) == 6


def test_a_rank_alone_gives_up_after_the_timeout(features, tmp_path):
    """WORLD_SIZE=2 but the second rank never starts: rank 0 ends after ``--timeout`` with one line."""
    path, _ = features
    out = tmp_path / "m.h5"
    env = _env(RANK="0", LOCAL_RANK="0", WORLD_SIZE="2", MASTER_ADDR="127.0.0.1", MASTER_PORT=str(_free_port()))
    t0 = time.monotonic()
    r = subprocess.run([sys.executable, "-m", "lightgluestick", "match-pairs", "--features", str(path), "--pairs",
                        "exhaustive", "--out", str(out), "--device", "cpu", "--timeout", "3"], env=env,
                       capture_output=True, text=True, timeout=120)
    assert time.monotonic() - t0 < 60
    ours = [line for line in r.stderr.splitlines() if line.startswith("lightgluestick:")]
    assert r.returncode == 1 and len(ours) == 1, r.stderr[-2000:]
    assert "rank 0 of 2: could not join the other ranks (gloo) within 3 s" in ours[0] and "internal" not in ours[0]
    assert not out.exists() and not parts_dir(out).exists()


@pytest.mark.slow
def test_torchrun_extract_two_ranks_equals_one(data_dir, tmp_path):
    """``extract`` sharded the same way: groups of ``--flush-every`` images dealt to the ranks; the merged
    file equals the single-process one, and rank 0 reports the image rank 1 could not read."""
    root = data_dir / "line_images" / "images"
    names = sorted(p.name for p in root.glob("*_entry-P10_*.jpg"))[:3]
    if len(names) < 3:
        pytest.skip("entry-P10 images not found")
    d = tmp_path / "imgs"
    d.mkdir()
    for new, old in zip(("a.jpg", "c.jpg", "d.jpg"), names, strict=True):
        os.symlink(root / old, d / new)
    (d / "b_broken.jpg").write_bytes(b"\xff\xd8 not a jpeg")  # item 1 of 4: rank 1's at flush-every 1
    opts = ["--max-keypoints", "64", "--max-lines", "30", "--resize", "240", "--device", "cpu",
            "--num-workers", "0", "--flush-every", "1", "--threads", "1"]
    one, two = tmp_path / "one.h5", tmp_path / "two.h5"
    rep = extract_features(d, one, num_workers=0, flush_every=1, threads=1, progress=False, **OPTS)
    assert rep.extracted == ["a.jpg", "c.jpg", "d.jpg"] and list(rep.failed) == ["b_broken.jpg"]
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node=2", "--standalone", "-m",
           "lightgluestick", "extract", "--images", str(d), "--out", str(two), "--timeout", "120"] + opts
    r = subprocess.run(cmd, env=_env(), capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    said = [line for line in r.stdout.splitlines() if line.startswith("extracted")]
    assert len(said) == 1 and "extracted 3 image(s)" in said[0], r.stdout
    warn = [line for line in r.stderr.splitlines() if "warning" in line and "could not be used" in line]
    assert len(warn) == 1 and "'b_broken.jpg'" in warn[0], r.stderr[-3000:]
    assert not parts_dir(two).exists()
    data = _assert_identical(one, two)
    assert sorted(k.split("/")[0] for k in data if k.endswith("/keypoints")) == ["a.jpg", "c.jpg", "d.jpg"]
