"""FMI 2.0 co-simulation packaging: ``modelDescription.xml``, the shared library, the zip.

An FMU is a zip with ``modelDescription.xml`` (the variables, their units and value
references), the compiled model under ``binaries/<platform>/<modelIdentifier>.so`` and,
here, its C sources under ``sources/`` so that it can be rebuilt for another platform.
The C side is ``templates/fmu_frame.c.in`` (the standard's functions, static memory, one
instance per process) around a model part; see docs/c-export.md.
"""

from __future__ import annotations

import platform
import shutil
import uuid
import zipfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from xml.sax.saxutils import quoteattr

from mpc_share._atomic import temporary_sibling
from mpc_share._compiled import c_compiler, run_tool
from mpc_share.codegen._sources import CodegenError

__all__ = ["UNITS", "FMUInfo", "Variable", "build_fmu", "fmi_unit", "model_description",
           "new_guid"]

# SI decomposition of every unit the FMUs use (FMI 2.0 BaseUnit exponents).
UNITS: dict[str, dict[str, int]] = {
    "m": {"m": 1},
    "s": {"s": 1},
    "rad": {"rad": 1},
    "m/s": {"m": 1, "s": -1},
    "rad/s": {"rad": 1, "s": -1},
    "1/m": {"m": -1},
    "N.m": {"kg": 1, "m": 2, "s": -2},
    "N.m/rad": {"kg": 1, "m": 2, "s": -2, "rad": -1},
    "N.s/rad": {"kg": 1, "m": 1, "s": -1, "rad": -1},
}



def fmi_unit(unit: str) -> str | None:
    """The FMU spelling of a unit of the package's tables: ASCII ``.`` for the product dot
    (``N·m/rad`` → ``N.m/rad``), ``None`` for a pure number (``-``)."""
    return None if unit == "-" else unit.replace("·", ".")


# Compiler flags of the shared library: those of the exported Makefile plus -fPIC, and
# hidden visibility so that only the FMI functions are exported.
_CFLAGS = ("-O2", "-Wall", "-Wextra", "-Werror", "-ffp-contract=off", "-fPIC",
           "-fvisibility=hidden")


@dataclass(frozen=True)
class Variable:
    """One scalar variable of an FMU.

    ``kind`` is ``Real`` or ``Integer``; ``causality`` ``input``, ``output`` or
    ``parameter``; ``variability`` ``continuous``, ``discrete``, ``tunable`` or ``fixed``.
    ``vr`` is the value reference (index into the C arrays ``reals`` / ``integers``).
    ``minimum`` / ``maximum`` (Real parameters): the declared range, in ``unit``; the FMU
    refuses a value outside it (``fmi2SetReal`` returns ``fmi2Error``). ``None``: no bound.
    """

    name: str
    vr: int
    kind: str
    causality: str
    variability: str
    start: float
    description: str
    unit: str | None = None
    minimum: float | None = None
    maximum: float | None = None

    @property
    def settable(self) -> int:
        """The C ``real_settable`` code: 0 no, 1 input, 2 tunable, 3 fixed parameter."""
        if self.causality == "input":
            return 1
        if self.causality == "parameter":
            return 2 if self.variability == "tunable" else 3
        return 0


@dataclass(frozen=True)
class FMUInfo:
    """What an FMU export wrote: its path, GUID, variables and co-simulation step (s)."""

    path: Path
    guid: str
    model_identifier: str
    variables: tuple[Variable, ...]
    step_size: float

    def names(self, causality: str) -> list[str]:
        """Names of the variables of one causality, in value-reference order."""
        return [v.name for v in self.variables if v.causality == causality]


def new_guid() -> str:
    """A fresh GUID in braces, as FMI tools print them."""
    return "{" + str(uuid.uuid4()) + "}"


def _number(value: float) -> str:
    return repr(float(value))


def model_description(*, model_name: str, model_identifier: str, guid: str,
                      description: str, variables: Sequence[Variable], step_size: float,
                      generation_tool: str) -> str:
    """The ``modelDescription.xml`` of an FMI 2.0 co-simulation FMU."""
    used = sorted({v.unit for v in variables if v.unit})
    unknown = [u for u in used if u not in UNITS]
    if unknown:
        raise CodegenError(f"no SI definition for unit(s) {', '.join(unknown)}")
    lines = ['<?xml version="1.0" encoding="UTF-8"?>',
             f'<fmiModelDescription fmiVersion="2.0" modelName={quoteattr(model_name)} '
             f'guid={quoteattr(guid)} description={quoteattr(description)} '
             f'generationTool={quoteattr(generation_tool)} '
             'variableNamingConvention="structured" numberOfEventIndicators="0">',
             f'  <CoSimulation modelIdentifier={quoteattr(model_identifier)} '
             'canHandleVariableCommunicationStepSize="true" canGetAndSetFMUstate="false" '
             'canSerializeFMUstate="false" providesDirectionalDerivative="false" '
             'canBeInstantiatedOnlyOncePerProcess="true"/>',
             "  <UnitDefinitions>"]
    for unit in used:
        exponents = " ".join(f'{k}="{e}"' for k, e in UNITS[unit].items())
        lines.append(f"    <Unit name={quoteattr(unit)}><BaseUnit {exponents}/></Unit>")
    lines += ["  </UnitDefinitions>",
              f'  <DefaultExperiment startTime="0.0" stepSize="{_number(step_size)}"/>',
              "  <ModelVariables>"]
    for v in variables:
        initial = ' initial="exact"' if v.causality in ("output", "parameter") else ""
        attributes = f" unit={quoteattr(v.unit)}" if v.unit and v.kind == "Real" else ""
        attributes += "".join(f' {name}="{_number(bound)}"' for name, bound
                              in (("min", v.minimum), ("max", v.maximum)) if bound is not None)
        start = _number(v.start) if v.kind == "Real" else str(int(v.start))
        lines += [f"    <ScalarVariable name={quoteattr(v.name)} valueReference=\"{v.vr}\" "
                  f"causality=\"{v.causality}\" variability=\"{v.variability}\"{initial} "
                  f"description={quoteattr(v.description)}>",
                  f"      <{v.kind}{attributes} start=\"{start}\"/>",
                  "    </ScalarVariable>"]
    lines += ["  </ModelVariables>", "  <ModelStructure>", "    <Outputs>"]
    # Outputs are computed in fmi2DoStep from the inputs at the start of the step: no
    # direct feedthrough within one communication point.
    lines += [f'      <Unknown index="{i}" dependencies=""/>'
              for i, v in enumerate(variables, start=1) if v.causality == "output"]
    lines += ["    </Outputs>", "  </ModelStructure>", "</fmiModelDescription>", ""]
    return "\n".join(lines)


def platform_folder() -> str:
    """The FMI 2.0 binaries folder of this machine (``linux64`` …)."""
    system = {"Linux": "linux", "Darwin": "darwin", "Windows": "win"}.get(platform.system())
    if system is None:
        raise CodegenError(f"no FMI platform name for {platform.system()}")
    return f"{system}{64 if platform.architecture()[0] == '64bit' else 32}"


def build_fmu(out: Path, *, model_identifier: str, xml: str, sources: Path,
              c_files: Sequence[str], objects: Sequence[Path] = (),
              include_dirs: Sequence[str] = (".",)) -> Path:
    """Compile ``c_files`` (relative to ``sources``) and ``objects`` into the FMU's shared
    library and write the FMU to ``out`` atomically (nothing is left on failure)."""
    compiler = c_compiler()
    if compiler is None:
        raise CodegenError("an FMU needs a C compiler (gcc or cc on PATH, or $CC)")
    build = sources / "build_fmu"
    build.mkdir(exist_ok=True)
    library = build / f"{model_identifier}.so"
    command = [compiler, *_CFLAGS, "-shared", *(f"-I{d}" for d in include_dirs),
               *c_files, *(str(o) for o in objects), "-o", str(library), "-lm"]
    done = run_tool(command, cwd=sources)
    if done.returncode != 0:
        raise CodegenError(f"compiling the FMU failed: {' '.join(done.stderr.split())[-400:]}")
    with temporary_sibling(out) as temp:
        with zipfile.ZipFile(temp, "w", zipfile.ZIP_DEFLATED) as fmu:
            fmu.writestr("modelDescription.xml", xml)
            fmu.write(library, f"binaries/{platform_folder()}/{model_identifier}.so")
            for path in sorted(sources.rglob("*")):
                relative = path.relative_to(sources)
                if path.is_file() and relative.parts[0] not in ("build", "build_fmu"):
                    fmu.write(path, f"sources/{relative.as_posix()}")
    shutil.rmtree(build, ignore_errors=True)
    return out
