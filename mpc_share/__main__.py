"""``python -m mpc_share``: the same as the ``mpc-share`` command."""

from mpc_share.cli import main

if __name__ == "__main__":
    main()
