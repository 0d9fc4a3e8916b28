"""The documentation: references that resolve, schemas that match the code, an up-to-date
CLI reference, and no citation of documents or issue numbers users cannot look up."""

from __future__ import annotations

import json
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

import mpc_share
from mpc_share.logs import SCHEMA, STATE_COLUMNS

ROOT = Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs"

# A contract outside the repository ("SPEC §7", "SPEC.md"), issue numbers and the
# acceptance wording of issues: none of them resolves for a user of the repository.
FORBIDDEN = re.compile(r"\bSPEC|§|[Ii]ssue [0-9]|Done means")
TEXT_SUFFIXES = {".py", ".md", ".toml", ".json", ".ipynb", ".cff", ".yml", ".yaml", ".txt",
                 ".in", ".c", ".h", ".cfg", ""}
SKIP_PARTS = {".git", "site", ".cache", "__pycache__", ".ci-venv", ".venv", "build",
              ".pytest_cache", ".ruff_cache"}


def _repository_files() -> list[Path]:
    """Text files of the package, docs, notebooks, benchmarks, tests and root files."""
    files = [p for p in ROOT.iterdir() if p.is_file() and p.suffix in TEXT_SUFFIXES
             and not p.name.startswith(".")]
    for folder in ("mpc_share", "docs", "notebooks", "benchmarks", "tests", ".ci"):
        for path in (ROOT / folder).rglob("*"):
            if (path.is_file() and path.suffix in TEXT_SUFFIXES
                    and not SKIP_PARTS & set(path.relative_to(ROOT).parts)):
                files.append(path)
    return sorted(set(files) - {Path(__file__).resolve()})


def _hits(paths, root: Path) -> list[str]:
    found = []
    for path in paths:
        try:
            text = path.read_text(encoding="utf-8")
        except UnicodeDecodeError:
            continue  # binary data (reference.bin, images)
        for number, line in enumerate(text.splitlines(), 1):
            if FORBIDDEN.search(line):
                found.append(f"{path.relative_to(root)}:{number}: {line.strip()[:120]}")
    return found


def test_forbidden_pattern_is_not_vacuous():
    for cited in ("see SPEC §7", "SPEC.md", "(issue 5)", "the Issue 12 list", "Done means"):
        assert FORBIDDEN.search(cited), cited
    for fine in ("INSPECT the log", "specification", "an issue with the log", "section 7"):
        assert not FORBIDDEN.search(fine), fine


def test_no_outside_references_in_the_repository():
    files = _repository_files()
    assert any(p.name == "_export.py" for p in files)  # the C template strings are scanned
    assert any(p.suffix == ".ipynb" for p in files) and any(p.suffix == ".toml" for p in files)
    hits = _hits(files, ROOT)
    assert not hits, "cite a docs page instead:\n" + "\n".join(hits)


@pytest.mark.needs_cc
def test_no_outside_references_in_a_generated_c_export(tmp_path):
    out = tmp_path / "solver"
    info = mpc_share.export_c(out, reference_duration=1.0)
    files = [out / name for name in info.files]
    assert any(p.name == "mpc_share_step.h" for p in files)
    hits = _hits(files, out)
    assert not hits, "\n".join(hits)


# "docs/page.md", "docs/schemas/log.schema.json", ... as cited in code, data and pages.
DOC_REFERENCE = re.compile(r"\bdocs/[A-Za-z0-9_./-]*[A-Za-z0-9_]")


def test_every_cited_docs_page_exists():
    cited: dict[str, str] = {}
    for path in _repository_files():
        try:
            text = path.read_text(encoding="utf-8")
        except UnicodeDecodeError:
            continue
        for match in DOC_REFERENCE.finditer(text):
            cited.setdefault(match.group(0), str(path.relative_to(ROOT)))
    assert "docs/model.md" in cited and "docs/log-format.md" in cited
    missing = {ref: where for ref, where in cited.items() if not (ROOT / ref).exists()}
    assert not missing, missing


def test_cli_reference_is_up_to_date():
    result = subprocess.run([sys.executable, str(DOCS / "gen_cli.py"), "--check"],
                            capture_output=True, text=True, cwd=ROOT)
    assert result.returncode == 0, result.stderr + " (run: python docs/gen_cli.py)"


def test_cli_reference_lists_every_command():
    from mpc_share.cli import COMMAND_MODULES

    page = (DOCS / "cli-reference.md").read_text(encoding="utf-8")
    for name in COMMAND_MODULES:
        assert f"\n## {name}\n" in page, name
    assert "`--fix <list[str]>`" in page  # options are rendered, not only commands


def test_every_page_is_in_the_navigation():
    config = (ROOT / "mkdocs.yml").read_text(encoding="utf-8")
    nav = set(re.findall(r":\s*([\w/.-]+\.(?:md|ipynb))\s*$", config, flags=re.M))
    pages = {str(p.relative_to(DOCS)) for p in DOCS.rglob("*.md")}
    notebooks = {f"notebooks/{p.name}" for p in (ROOT / "notebooks").glob("*.ipynb")}
    assert pages | notebooks == nav


# -- schemas -----------------------------------------------------------------------------
jsonschema = pytest.importorskip("jsonschema")


def _schema(name: str) -> dict:
    schema = json.loads((DOCS / "schemas" / name).read_text(encoding="utf-8"))
    jsonschema.Draft202012Validator.check_schema(schema)
    return schema


def test_log_schema_matches_the_code():
    schema = _schema("log.schema.json")
    known = {**SCHEMA, **STATE_COLUMNS}
    assert set(schema["properties"]) == set(known)
    for name, spec in known.items():
        assert schema["properties"][name]["x-unit"] == spec.unit, name
    assert schema["required"] == [n for n, s in SCHEMA.items() if s.required]


@pytest.fixture(scope="module")
def short_log():
    track, vehicle = mpc_share.load_track("meander"), mpc_share.load_vehicle()
    profile = ([0.0, 10.0, 20.0, 30.0], [12.5, 22.0, 12.5, 22.0])
    run = mpc_share.simulate(track, vehicle, mpc_share.load_driver("paper:S2"), profile,
                             duration=30.0, motor_noise=0.5, seed=4)
    return vehicle, run.log


def test_a_simulated_log_follows_the_log_schema(short_log):
    _, log = short_log
    schema = _schema("log.schema.json")
    columns = {name: [float(x) for x in values] for name, values in log.items()}
    jsonschema.validate(columns, schema)
    missing = dict(columns)
    del missing["gamma_d"]
    with pytest.raises(jsonschema.ValidationError, match="gamma_d"):
        jsonschema.validate(missing, schema)


def test_an_identification_result_follows_the_result_schema(short_log, tmp_path):
    from dataclasses import asdict

    from mpc_share._provenance import provenance

    vehicle, log = short_log
    options = mpc_share.IdentifyOptions(ident_range=(2.0, 20.0), valid_range=(20.0, 29.0),
                                        fix={"T_N": 0.1}, exclude=[(0, 3.0, 4.0)])
    result = mpc_share.identify(log, vehicle, options=options)
    schema = _schema("result.schema.json")
    document = json.loads(result.to_json())
    jsonschema.validate(document, schema)
    # Every solver the result can name (the main fit's algorithm) is in the schema.
    from mpc_share.identification._shooting import ALGORITHMS
    for algorithm in ALGORITHMS.values():
        jsonschema.validate({**document, "solver": {**document["solver"],
                                                    "algorithm": algorithm}}, schema)
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate({**document, "solver": {**document["solver"],
                                                    "algorithm": "Newton"}}, schema)
    path = tmp_path / "log.csv"
    mpc_share.write_log(path, log)
    document["provenance"] = json.loads(json.dumps(provenance([path], asdict(options))))
    jsonschema.validate(document, schema)
    assert mpc_share.IdentifyOptions(**document["provenance"]["options"]) == options
    for broken in ({"unknown_option": 1}, {"method": "ls"}):
        bad = {**document, "provenance": {**document["provenance"],
                                          "options": {**document["provenance"]["options"],
                                                      **broken}}}
        with pytest.raises(jsonschema.ValidationError):
            jsonschema.validate(bad, schema)
    document["params"]["Kp"]["std"] = "small"
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(document, schema)


def _flatten(table: dict, prefix: str = "") -> dict[str, object]:
    """``{"limits": {"gamma_a_max": 5.0}}`` → ``{"limits.gamma_a_max": 5.0}``."""
    flat: dict[str, object] = {}
    for key, value in table.items():
        if isinstance(value, dict):
            flat |= _flatten(value, f"{prefix}{key}.")
        else:
            flat[f"{prefix}{key}"] = value
    return flat


def test_example_mpc_settings_load_and_state_the_defaults():
    path = DOCS / "examples" / "mpc_settings.toml"
    values = _flatten(tomllib.loads(path.read_text(encoding="utf-8")))
    settings = mpc_share.MPCSettings.from_toml(path)
    defaults = _flatten(mpc_share.MPCSettings().to_dict())
    assert settings == mpc_share.MPCSettings()
    assert len(values) >= 25 and {"weights.w_share", "qp.solver", "adaptive.risk_onset"} \
        <= set(values)
    for name, value in values.items():
        assert value == defaults[name], name


def test_mpc_settings_schema_is_up_to_date_and_matches_the_settings():
    result = subprocess.run([sys.executable, str(DOCS / "gen_mpc_schema.py"), "--check"],
                            capture_output=True, text=True, cwd=ROOT)
    assert result.returncode == 0, result.stderr + " (run: python docs/gen_mpc_schema.py)"
    schema = _schema("mpc_settings.schema.json")
    defaults = mpc_share.MPCSettings().to_dict()
    jsonschema.validate(defaults, schema)
    jsonschema.validate(tomllib.loads((DOCS / "examples" / "mpc_settings.toml").read_text(
        encoding="utf-8")), schema)

    def keys(node: dict, prefix: str = "") -> dict[str, object]:
        found = {}
        for name, entry in node["properties"].items():
            assert entry["description"], prefix + name
            if entry["type"] == "object":
                found |= keys(entry, f"{prefix}{name}.")
            else:
                found[prefix + name] = entry["default"]
        return found

    assert keys(schema) == _flatten(defaults)
    assert schema["properties"]["qp"]["properties"]["solver"]["enum"] == ["daqp", "osqp"]
    for bad in ({"w_share": 1.0}, {"limits": {"gamma_a_max": "5"}},
                {"qp": {"solver": "gurobi"}}, {"qp": {"osqp": {"max_iterx": 3}}}):
        with pytest.raises(jsonschema.ValidationError):
            jsonschema.validate(bad, schema)


def test_the_site_loads_no_script_from_outside():
    """The diagrams' mermaid ships with the site (the theme takes a ``mermaid`` the page
    defines and fetches one from a CDN otherwise), and no font service is called."""
    text = (ROOT / "mkdocs.yml").read_text(encoding="utf-8")
    block = re.search(r"^extra_javascript:\n((?:  - .*\n)+)", text, re.MULTILINE)
    assert block, "mkdocs.yml: no extra_javascript list"
    scripts = [line.strip()[2:].strip() for line in block.group(1).splitlines()]
    assert scripts and not any(s.startswith(("http:", "https:", "//")) for s in scripts)
    mermaid = DOCS / "javascripts" / "mermaid.min.js"
    assert f"javascripts/{mermaid.name}" in scripts
    tail = mermaid.read_bytes()[-400:].decode("utf-8", "replace")
    assert 'globalThis["mermaid"]' in tail  # it defines the global the theme looks for
    assert (DOCS / "javascripts" / "mermaid.LICENSE").read_text().startswith(
        "The MIT License")
    assert re.search(r"^theme:\n(?:  .*\n)*?  font: false", text, re.MULTILINE)
    pages_with_diagrams = [p for p in DOCS.glob("*.md") if "```mermaid" in p.read_text()]
    assert pages_with_diagrams  # what the local copy is for
