"""Every name re-exported at the top level resolves to the stage's object."""

import lightgluestick


def test_all_exports_resolve():
    for name in lightgluestick.__all__:
        assert getattr(lightgluestick, name) is not None, name


def test_unknown_attribute():
    import pytest

    with pytest.raises(AttributeError):
        lightgluestick.does_not_exist
