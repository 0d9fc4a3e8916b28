"""Before/after table of the missing-dynamics allowance from misspecification-suite runs.

Reads ``results/identify_misspec_<TAG>.json`` and the result files kept in the suite's
cache, and scores each run again (``score_run``) as the code stood before the allowance
(the intervals' widening by ``K·|shift|`` removed, ``missing_dynamics`` warnings dropped:
the fit and the other checks do not depend on it), as measured, with the window-spread
rule (``window_spread`` naming only parameters whose widened interval is narrower than
±50 %), and with other factors ``K`` (``KAPPAS=1,3`` in the environment). Prints Markdown.

Usage: identify_misspec_compare.py CACHE TAG [TAG ...]
"""

import copy
import json
import os
import statistics as st
import sys
from collections import Counter
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from identify_misspec import FAMILIES, RESULTS, score_run  # noqa: E402

K = 2.0


KAPPA = [float(x) for x in os.environ.get("KAPPAS", "").split(",") if x]


def window_rule(res):
    res = copy.deepcopy(res)
    w = res["data"].get("adequacy", {}).get("windows")
    keep = []
    for x in res["warnings"]:
        if x["code"] == "window_spread" and w:
            named = [
                n
                for n in x["params"]
                if res["params"][n]["ci95"] is None
                or 0.5
                * (res["params"][n]["ci95"][1] - res["params"][n]["ci95"][0])
                / abs(res["params"][n]["value"])
                <= 0.5
            ]
            if not named:
                continue
            x = dict(x, params=named)
        keep.append(x)
    res["warnings"] = keep
    return res


def with_allowance(res, k):
    """``res`` as if the missing-dynamics allowance were ``k·|shift|`` instead of the
    measured ``K·|shift|`` (``k = 0``: the code before it), ``missing_dynamics`` warnings
    dropped. Taking ``K·|shift|`` off never moves an interval's side past the estimate."""
    res = copy.deepcopy(res)
    dyn = res["data"].get("adequacy", {}).get("dynamics")
    res["warnings"] = [w for w in res["warnings"] if w["code"] != "missing_dynamics"]
    if dyn and dyn["p_value"] < 0.01:
        for n, s in dyn["shift"].items():
            p = res["params"][n]
            if p["ci95"] is None or p.get("at_bound") or s == 0:
                continue
            lo, hi = p["ci95"]
            off, on = K * abs(s), k * abs(s)
            lo = lo + off if lo + off < p["value"] else lo
            hi = hi - off if hi - off > p["value"] else hi
            p["ci95"] = [lo - on, hi + on]
    return res


rows = {}
hw = {}
CACHE = Path(sys.argv[1])
for tag in sys.argv[2:]:
    d = json.load(open(RESULTS / f"identify_misspec_{tag}.json"))
    for r in d["runs"]:
        fam = r["family"]
        key = r["log"].split("/")[-1].split(".")[0]
        expect = FAMILIES[fam].expect
        for side in ("before", "after", "after+window rule") + tuple(f"k={k}" for k in KAPPA):
            row = rows.setdefault(
                (fam, r["variant"], side),
                {
                    "n": 0,
                    "ok": 0,
                    "cw": 0,
                    "cwp": [],
                    "warned": 0,
                    "cov": 0,
                    "int": 0,
                    "timeout": 0,
                    "refused": 0,
                    "cpu": [],
                },
            )
            row["n"] += 1
            if r.get("outcome") == "generator_error":
                continue
            row["cpu"].append(r.get("cpu_s") or 0)
            res = None
            if r["exit_code"] == 0:
                res = json.load(open(CACHE / f"{key}.result.json"))
                if side == "before":
                    res = with_allowance(res, 0.0)
                elif side.startswith("k="):
                    res = with_allowance(res, float(side[2:]))
                elif side == "after+window rule":
                    res = window_rule(res)
            sc = score_run(
                res,
                r["exit_code"],
                min(r["wall_s"], 59.0) if r["exit_code"] is not None else r["wall_s"],
                r["reference"],
                expect,
            )
            row["ok"] += sc["ok"]
            row["cw"] += bool(sc["confident_wrong"])
            row["cwp"] += sc["confident_wrong"]
            row["warned"] += bool(sc["warnings"])
            row["cov"] += sc["covered"]
            row["int"] += sc["interval_count"]
            row["timeout"] += r["exit_code"] is None
            row["refused"] += r["exit_code"] == 2
            if res is not None and fam == "clean":
                for n, p in res["params"].items():
                    if p.get("fixed") or p["ci95"] is None or n == "tau_p":
                        continue
                    hw.setdefault((side, n), []).append(
                        0.5 * (p["ci95"][1] - p["ci95"][0]) / abs(r["reference"][n])
                    )
print("| family | variant | side | ok | CW runs | CW parameters | refused | timeouts "
      "(300 s) | warned | coverage | CPU median s |")
print("|---|---|---|---|---|---|---|---|---|---|---|")
for (fam, var, side), v in rows.items():
    named = ", ".join(f"{k} {n}" for k, n in Counter(v["cwp"]).items()) or "–"
    coverage = v["cov"] / v["int"] if v["int"] else float("nan")
    cpu = st.median(v["cpu"]) if v["cpu"] else float("nan")
    print(f"| {fam} | {var} | {side} | {v['ok']}/{v['n']} | {v['cw']} | {named} | "
          f"{v['refused']} | {v['timeout']} | {v['warned']} | {coverage:.2f} | {cpu:.0f} |")
print()
names = ["Kp", "Kc", "T_I", "T_L", "Kr", "Kt", "T_N"]
print("| clean logs | " + " | ".join(names) + " |")
print("|---|" + "---|" * len(names))
for side in ["before", "after"] + [f"k={k}" for k in KAPPA]:
    print(
        f"| {side} | "
        + " | ".join(f"{st.median(hw[(side, n)]):.3f}" if (side, n) in hw else "–" for n in names)
        + " |"
    )
