"""Built-in parameter sets and tracks, shipped as TOML files inside the package.

``drivers/`` holds the paper's Table 1 (addressable as ``paper:default``, ``paper:S1`` …
``paper:S5``), ``vehicles/`` the default vehicle and ``tracks/`` the built-in tracks
(``meander``, ``highway``, ``distraction``). The repository's ``models/`` folder is a
symbolic link to this one.
"""
