"""Adapters for other projects' pipelines (layer 5): LightGlueStick as a line extractor and matcher of
LIMAP 2 (:mod:`.limap`; PyPI ``pylimap``, :func:`.limap.register` adds it to LIMAP's registries) and as a
matcher of hloc's ``matchers/`` (:mod:`.hloc`; hloc is not on PyPI, the shim follows its call contract).

Neither adapter imports its project at import time, and importing this package imports neither adapter
(each pulls in torch and the matcher when used). How to install and call them: docs/integrations.md.
"""

__all__ = ["limap", "hloc"]
