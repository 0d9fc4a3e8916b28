"""The benchmark scripts the identification tests use: the independent generator
(``gen``), the misspecification suite's scoring (``score_run``), and a drive of the
generator identified with default options (``identified_drive``, ``confident_wrong``)."""

import sys
from pathlib import Path

from mpc_share.identification import IdentResult, identify
from mpc_share.params import load_vehicle

BENCH = Path(__file__).resolve().parents[1] / "benchmarks"
sys.path.insert(0, str(BENCH))
import independent_generator as gen  # noqa: E402
from identify_misspec import score_run  # noqa: E402

__all__ = ["BENCH", "confident_wrong", "gen", "identified_drive", "score_run"]


def identified_drive(driver: str, seed: int, **variant) -> tuple[IdentResult, dict]:
    """The generator's 120 s drive of ``driver`` (a configuration's fields in
    ``variant``) identified with default options: the result and the drive's truth."""
    log, truth = gen.generate(gen.GeneratorConfig(driver=driver, seed=seed, **variant))
    return identify(log, load_vehicle()), truth


def confident_wrong(result: IdentResult, truth: dict) -> list[str]:
    """The parameters the misspecification suite scores as confidently wrong."""
    return score_run(result.to_dict(), 0, 1.0, truth["driver"])["confident_wrong"]
