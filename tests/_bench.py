"""The benchmark scripts the identification tests use: the independent generator
(``gen``) and the misspecification suite's scoring (``score_run``)."""

import sys
from pathlib import Path

BENCH = Path(__file__).resolve().parents[1] / "benchmarks"
sys.path.insert(0, str(BENCH))
import independent_generator as gen  # noqa: E402
from identify_misspec import score_run  # noqa: E402

__all__ = ["BENCH", "gen", "score_run"]
