"""Image collections (layer 5): ``extract`` every image of a folder into one ``features.h5``, then
``match-pairs`` into one ``matches.h5``, both in hloc's layout where hloc has a key, resumable and crash-safe.

* :func:`extract_features` (:mod:`.extract`): the layout of ``features.h5``;
* :func:`match_pairs` (:mod:`.match`): the layout of ``matches.h5``, batched matching;
* :mod:`.names`: image names, image lists, pairs files, hloc's pair names;
* :mod:`.store`: how the outputs survive ``kill -9``, one writer per output, ``overwrite`` replacing only whole;
* :mod:`.checks`: what every reader of these files checks (keys, shapes, dtypes, index ranges) and the
  fingerprints that tie stored matches to the features they index;
* :mod:`.distributed`: both steps sharded over the processes of ``torchrun`` (the output does not depend
  on their number).
* :func:`to_colmap`, :func:`reconstruct` (:mod:`.colmap`, the extra ``[sfm]``): a COLMAP database and
  COLMAP's incremental mapping (CLI: :mod:`.to_colmap_cli`, :mod:`.reconstruct_cli`).
"""

from .colmap import ColmapConfig, ColmapReport, ReconstructionSummary, reconstruct, to_colmap
from .extract import FEATURES_FORMAT, ExtractReport, extract_features, failure_summary
from .match import MATCHES_FORMAT, FeaturesFile, MatchReport, match_items, match_pairs, skipped_summary
from .names import exhaustive_pairs, names_to_pair, pairs_from_spec, read_pairs, sequential_pairs, unique_pairs
from .store import Entry, H5Store

__all__ = ["extract_features", "ExtractReport", "failure_summary", "FEATURES_FORMAT",
           "match_pairs", "MatchReport", "skipped_summary", "match_items", "FeaturesFile", "MATCHES_FORMAT",
           "names_to_pair", "pairs_from_spec", "read_pairs", "exhaustive_pairs", "sequential_pairs", "unique_pairs",
           "Entry", "H5Store", "to_colmap", "ColmapConfig", "ColmapReport", "reconstruct", "ReconstructionSummary"]
