"""Each piece of shared knowledge lives in one place: these tests read the source (product and lab) and
fail where a second copy comes back."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PRODUCT = ROOT / "lightgluestick"
LAB = ROOT / "lab" / "lightgluestick_lab"


def _sources(*roots: Path):
    for root in roots:
        if root.is_dir():
            for f in sorted(root.rglob("*.py")):
                yield f, f.read_text()


def _rel(f: Path) -> str:
    return f.relative_to(ROOT).as_posix()


def test_one_table_of_feature_types():
    """Descriptor sizes per feature type are written only in lightgluestick.weights.FEATURE_TYPES."""
    table = re.compile(r"""["'](aliked|disk|superpoint)["']\s*:\s*(128|256)\b""")
    found = [_rel(f) for f, text in _sources(PRODUCT, LAB) if table.search(text)]
    assert not found, found


def test_the_feature_table_agrees_with_its_readers():
    from lightgluestick import weights
    from lightgluestick.features import EXTRACTORS
    from lightgluestick.frontend import FEATURES
    from lightgluestick.integrations.common import DESCRIPTOR_DIM
    from lightgluestick.matching import FEATURE_DIMS
    from lightgluestick.matching.onnx import FEATURE_DESCRIPTOR_DIMS

    assert set(EXTRACTORS) == set(FEATURES) == set(weights.FEATURE_TYPES)
    for dims in (FEATURE_DIMS, DESCRIPTOR_DIM, FEATURE_DESCRIPTOR_DIMS):
        assert dims == {k: t.descriptor_dim for k, t in weights.FEATURE_TYPES.items()}
    for name, t in weights.FEATURE_TYPES.items():
        assert t.extractor_weights in weights.REGISTRY, name
        assert t.default_matcher is None or t.default_matcher in weights.REGISTRY, name
        assert weights.DEFAULT_MATCHER[name] == t.default_matcher
        assert t.extractor_licence == weights.REGISTRY[t.extractor_weights].licence


def test_one_default_weight_fallback():
    """Only lightgluestick.weights.matcher_weights looks a feature type's default matcher weights up."""
    lookup = re.compile(r"\b(DEFAULT_MATCHER|DEFAULT_WEIGHTS)\s*(\[|\.get\()")
    found = [_rel(f) for f, text in _sources(PRODUCT, LAB) if lookup.search(text)]
    assert not found, found


def test_matcher_weights_falls_back_to_the_table_with_one_error():
    from lightgluestick import weights

    assert weights.matcher_weights("x.pth", "superpoint") == "x.pth"
    assert weights.matcher_weights(None, "aliked") == weights.FEATURE_TYPES["aliked"].default_matcher
    with pytest.raises(ValueError, match="no default matcher weights"):
        weights.matcher_weights(None, "superpoint")
    with pytest.raises(ValueError, match="features must be one of"):
        weights.matcher_weights(None, "sift")


def test_one_descriptor_size_check():
    """Only lightgluestick.matching.validate.check_descriptor_dim words a descriptor-size mismatch."""
    wording = re.compile(r"-d descriptors|-dimensional|descriptor dimension \{")
    found = [_rel(f) for f, text in _sources(PRODUCT, LAB)
             if f.name != "validate.py" and any(wording.search(line) and ("f\"" in line or "f'" in line)
                                                 for line in text.splitlines())]
    assert not found, found
    from lightgluestick.matching import check_descriptor_dim

    check_descriptor_dim(128, 128)
    check_descriptor_dim(None, 256)
    with pytest.raises(ValueError, match="the matcher expect 128-d descriptors, the features give 256-d"):
        check_descriptor_dim(128, 256)


def test_one_device_resolver():
    """``resolve_device`` is defined once (lightgluestick.frontend) and every --device check calls it."""
    defs = [_rel(f) for f, text in _sources(PRODUCT, LAB) if re.search(r"^def resolve_device\(", text, re.M)]
    assert defs == ["lightgluestick/frontend.py"], defs
    from lightgluestick import frontend, pipeline

    assert pipeline.resolve_device is frontend.resolve_device
    for f, text in _sources(PRODUCT, LAB):
        body = text.split("def _check_device(", 1)[1].split("\ndef ", 1)[0] if "def _check_device(" in text else ""
        assert not body or "resolve_device(" in body, _rel(f)


#: options of one meaning wherever they appear (``--weights``, ``--features``, ``--lines`` also name other
#: things in some commands: a features file, a count of lines, a training checkpoint)
SHARED_OPTIONS = ("--max-keypoints", "--max-lines", "--device", "--depth-confidence", "--width-confidence",
                  "--resize", "--superpoint-weights", "--num-workers")
#: the training timer's budgets are the training recipe's positive counts, not a pipeline's limits
OWN_MEANING = {("lab/lightgluestick_lab/train/timing.py", "--max-keypoints"),
               ("lab/lightgluestick_lab/train/timing.py", "--max-lines")}


def test_shared_options_are_declared_once():
    """The options several commands take are declared only in lightgluestick/options.py."""
    found = []
    for f, text in _sources(PRODUCT, LAB):
        if f.name == "options.py" and f.parent == PRODUCT:
            continue
        for opt in SHARED_OPTIONS:
            if re.search(r"add_argument\(\s*[\"']" + re.escape(opt) + r"[\"']", text) and (_rel(f), opt) not in OWN_MEANING:
                found.append(f"{_rel(f)}: {opt}")
    assert not found, found


def _parsers_with(option: str):
    import argparse

    from lightgluestick.cli import build_parser

    stack = [("lightgluestick", build_parser())]
    seen = []
    while stack:
        prog, parser = stack.pop()
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                stack.extend((f"{prog} {name}", sub) for name, sub in action.choices.items())
            elif option in action.option_strings:
                seen.append((prog, action))
    return seen


@pytest.mark.parametrize("option", ["--max-keypoints", "--max-lines"])
def test_every_command_with_a_limit_takes_minus_one_for_all(option):
    found = _parsers_with(option)
    progs = {p for p, _ in found}
    assert {"lightgluestick match", "lightgluestick extract", "lightgluestick eval suite"} <= progs, progs
    for prog, action in found:
        assert action.type is not None and action.type("-1") is None, prog  # None: no limit
        assert action.type("0") == 0 and action.type("5") == 5, prog


def test_every_rename_into_place_goes_through_durable():
    """``os.replace`` / ``os.rename`` appear only in lightgluestick/durable.py (which fsyncs around them)."""
    found = [_rel(f) for f, text in _sources(PRODUCT, LAB)
             if re.search(r"\bos\.(replace|rename)\(", text) and _rel(f) != "lightgluestick/durable.py"]
    assert not found, found


def test_no_library_code_switches_the_matplotlib_backend():
    found = [_rel(f) for f, text in _sources(PRODUCT, LAB) if re.search(r"matplotlib\.use\(|pyplot\.switch_backend\(", text)]
    assert not found, found


def test_viz_is_a_deprecated_shim_of_viz2d():
    import importlib
    import sys

    from lightgluestick import viz2d

    sys.modules.pop("lightgluestick.viz", None)
    with pytest.warns(DeprecationWarning, match="viz2d"):
        viz = importlib.import_module("lightgluestick.viz")
    assert viz.plot_lines is viz2d.save_lines and viz.plot_inliers is viz2d.save_inliers
    assert viz.plot_line_matches is viz2d.save_line_matches and viz.plot_point_matches is viz2d.save_point_matches


def test_one_file_hash():
    """Files are hashed only by lightgluestick.weights.file_sha256 (other hashes digest tensors in memory)."""
    found = []
    for f, text in _sources(PRODUCT, LAB):
        if _rel(f) == "lightgluestick/weights/__init__.py":
            continue
        for fn in ast.walk(ast.parse(text)):
            if isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
                src = ast.unparse(fn)
                if "hashlib." in src and re.search(r"\bopen\(|\.read_bytes\(", src):
                    found.append(f"{_rel(f)}: {fn.name}")
    assert not found, found
