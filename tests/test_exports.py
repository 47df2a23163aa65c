"""The top level holds what a user of the API needs, each name resolving to its stage's object."""

import importlib

import pytest

import lightgluestick


def test_all_exports_resolve_to_the_stage_objects():
    for name in lightgluestick.__all__:
        obj = getattr(lightgluestick, name)
        assert obj is not None, name
        if name in lightgluestick._EXPORTS:
            assert obj is getattr(importlib.import_module(lightgluestick._EXPORTS[name]), name), name


def test_the_top_level_is_small():
    assert len(lightgluestick.__all__) <= 12, lightgluestick.__all__
    for name in ("LightGlueStick", "Pipeline", "MatchResult", "Frontend", "Wireframe", "load_image", "viz2d"):
        assert name in lightgluestick.__all__, name


def test_the_rest_stays_importable_from_its_module():
    from lightgluestick.geometry import corner_error, warp_points
    from lightgluestick.lines import merge_endpoints
    from lightgluestick.matching import save_checkpoint
    from lightgluestick_lab.eval.metrics import APAccumulator

    assert all(callable(f) for f in (APAccumulator, corner_error, warp_points, merge_endpoints, save_checkpoint))
    with pytest.raises(AttributeError):
        _ = lightgluestick.merge_endpoints


def test_unknown_attribute():
    with pytest.raises(AttributeError):
        _ = lightgluestick.does_not_exist
