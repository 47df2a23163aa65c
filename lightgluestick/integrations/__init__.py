"""Adapters for other projects' pipelines (layer 5): LightGlueStick as a line extractor and matcher of
LIMAP's ``line2d`` registry (:mod:`.limap`) and as a matcher of hloc's ``matchers/`` (:mod:`.hloc`).

Neither project is on PyPI, so nothing here imports them: the classes follow their call contracts
(method names, option fields, input and output keys) by duck typing, and the README says how to register
them. Importing this package imports neither adapter (each pulls in torch and the matcher when used).
"""

__all__ = ["limap", "hloc"]
