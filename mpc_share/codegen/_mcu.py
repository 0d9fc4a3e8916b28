"""Flash and RAM of an export on a microcontroller, measured with the cross compiler.

``make mcu`` (templates ``Makefile.in``, ``mpc_share_mcu.c.in``, ``mpc_share_mcu.ld``)
cross-compiles the step and links it bare-metal with a vector table and a main loop;
:func:`measure_mcu` runs it in an export folder when the toolchain is installed and
reads the sizes it prints.
"""

from __future__ import annotations

import re
import shutil
from pathlib import Path

from mpc_share._compiled import run_tool

__all__ = ["MCU_CROSS", "MCU_FLAGS", "MCU_HOWTO", "mcu_readme", "measure_mcu"]

# The exported Makefile's defaults (CROSS, MCU_FLAGS): a Cortex-M4 with its
# single-precision FPU, the smallest common part the float export is meant for.
MCU_CROSS = "arm-none-eabi-"
MCU_FLAGS = "-mcpu=cortex-m4 -mthumb -mfloat-abi=hard -mfpu=fpv4-sp-d16"
MCU_HOWTO = ("install an arm-none-eabi toolchain with newlib (Debian/Ubuntu: `apt-get "
             "install gcc-arm-none-eabi libnewlib-arm-none-eabi`) and run `make mcu`")
_SIZES = re.compile(r"mcu: flash (\d+) bytes \(text (\d+) \+ data (\d+)\), "
                    r"RAM (\d+) bytes \(data \d+ \+ bss (\d+)\)")


def measure_mcu(folder: Path) -> dict | None:
    """``make mcu`` in the export ``folder``: its flash and RAM, bytes, or ``None``
    without the cross compiler. The build folder is removed afterwards.

    Raises
    ------
    CodegenError
        The cross build failed (the export does not build warning-free for the target).
    """
    from mpc_share.codegen._sources import CodegenError

    compiler = shutil.which(MCU_CROSS + "gcc")
    if compiler is None or shutil.which("make") is None:
        return None
    try:
        done = run_tool(["make", "-C", str(folder), "-j2", "mcu"])
        if done.returncode != 0:
            raise CodegenError("the cross build (make mcu) failed: "
                               f"{' '.join(done.stderr.split())[-400:]}")
        sizes = _SIZES.search(done.stdout)
        if sizes is None:
            raise CodegenError(f"make mcu printed no sizes: {done.stdout[-300:]}")
        version = run_tool([compiler, "-dumpversion"]).stdout.strip()
    finally:
        shutil.rmtree(folder / "build", ignore_errors=True)
    flash, text, data, ram, bss = (int(g) for g in sizes.groups())
    return {"flash_bytes": flash, "ram_bytes": ram, "text_bytes": text, "data_bytes": data,
            "bss_bytes": bss, "toolchain": f"{MCU_CROSS}gcc {version}", "flags": MCU_FLAGS,
            "note": "bare-metal link of the step with a vector table and a main loop "
                    "(make mcu); RAM is static storage, without the linker script's "
                    "8 KiB stack"}


def mcu_readme(sizes: dict | None) -> str:
    """The generated README's sentence on the microcontroller build."""
    if sizes is None:
        return (f"Flash and RAM were not measured at export time (no {MCU_CROSS}gcc): "
                f"{MCU_HOWTO}; it prints them.")
    return (f"Measured at export time with {sizes['toolchain']} ({sizes['flags']}): "
            f"flash {sizes['flash_bytes'] / 1024:.1f} KiB, RAM {sizes['ram_bytes'] / 1024:.1f} "
            "KiB of static storage (plus the stack the linker script reserves, 8 KiB); "
            "also in `export.json` (`mcu`).")
