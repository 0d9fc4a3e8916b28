site_name: mpc_share
site_description: >-
  Shared steering control between a driver and an automation: cybernetic driver model,
  identification from driving logs, shared-control MPC and its C export.
docs_dir: docs
site_dir: site
strict: true
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
exclude_docs: |
  _generated.py
  gen_cli.py
  gen_mpc_schema.py
  examples/

theme:
  name: material
  font: false  # the system's fonts: no font service to reach, the site works offline
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight

markdown_extensions:
  - admonition
  - attr_list
  - def_list
  - footnotes
  - tables
  - toc:
      permalink: true
  - pymdownx.details
  - pymdownx.highlight
  - pymdownx.inlinehilite
  - pymdownx.snippets:
      base_path: [docs]
      check_paths: true
  - pymdownx.superfences:
      custom_fences:
        - name: mermaid
          class: mermaid
          format: !!python/name:pymdownx.superfences.fence_code_format

# Mermaid (the diagrams of the home and model pages) served with the site, so that they
# draw offline: the theme loads it from a CDN unless the page defines it already.
# docs/javascripts/mermaid.min.js is mermaid 11.17.2's dist/mermaid.min.js (MIT licence,
# docs/javascripts/mermaid.LICENSE).
extra_javascript:
  - javascripts/mermaid.min.js

plugins:
  - search
  # The top-level names are documented on the API page and again with their subpackage:
  # a cross-reference goes to the copy on its own page, else the first.
  - autorefs:
      resolve_closest: true
  - mkdocs-jupyter:
      execute: false
      include_source: true
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: numpy
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            members_order: source
            filters: ["!^_"]
            show_if_no_docstring: false
            show_signature_annotations: true
            separate_signature: true
            merge_init_into_class: true
            docstring_section_style: list

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Model and conventions: model.md
  - Data:
      - Tracks: tracks.md
      - Log format: log-format.md
      - Column mappings: column-mappings.md
      - From your car's log: from-your-car.md
  - Identification:
      - Guide: identification.md
      - Result format: result-format.md
  - Simulation and sweeps: sweep.md
  - Simulation metrics: metrics.md
  - Shared-control MPC: mpc.md
  - For the driver you have not met: robust-shared-control.md
  - C export: c-export.md
  - Command line:
      - Conventions: cli.md
      - Reference: cli-reference.md
  - API reference:
      - mpc_share: api/index.md
      - Subpackages: api/subpackages.md
  - Migrating from MATLAB or python-control: migration.md
  - Notebooks:
      - Gallery: gallery.md
      - The main job: notebooks/00_main_job.ipynb
      - Driver model: notebooks/01_driver_model.ipynb
      - Identification: notebooks/02_identification.ipynb
      - Shared control: notebooks/03_shared_control.ipynb
      - C export: notebooks/04_codegen.ipynb
      - Adaptive authority: notebooks/05_adaptive.ipynb
  - Benchmarks: benchmarks.md
