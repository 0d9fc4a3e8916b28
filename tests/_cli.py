"""The command line run in-process for tests: ``run_cli(capsys, *args)``."""

from mpc_share.cli import main


def run_cli(capsys, *args) -> tuple[int, str, str]:
    """Run ``mpc-share ARGS`` (each argument through ``str``) and return its exit code,
    stdout and stderr."""
    code = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return code, out, err
