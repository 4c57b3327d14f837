# The documentation site: `.venv/bin/mkdocs build --strict` (pip install -e '.[docs]').
# It builds with no network: no external fonts (theme.font: false), no social cards.
# docs/hooks.py writes the generated reference pages (CLI, parameters, signals, CAN, experiments).
site_name: bench
site_description: Engine dynamometer and TES test-bench emulator after Strandh (Lund, 2002)
docs_dir: docs
site_dir: site
strict: true
exclude_docs: |
  hooks.py
  __pycache__/
hooks:
  - docs/hooks.py
theme:
  name: material
  font: false
  features:
    - navigation.sections
    - content.code.copy
plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          options:
            docstring_style: sphinx
            show_source: false
            show_root_heading: true
            members_order: source
markdown_extensions:
  - tables
  - toc:
      permalink: true
  - admonition
  - pymdownx.superfences
  - pymdownx.arithmatex:
      generic: true
# MathJax renders the thesis's equations in the browser (the build itself fetches nothing;
# offline, the equations show as their TeX source).
extra_javascript:
  - js/mathjax.js
  - https://cdn.jsdelivr.net/npm/mathjax@3/es5/tex-mml-chtml.js
validation:
  nav:
    omitted_files: info
  links:
    not_found: warn
    absolute_links: warn
    unrecognized_links: warn
nav:
  - Home: index.md
  - Using the bench:
      - Commands: commands.md
      - Experiments: experiments.md
      - Run folder: run-folder.md
      - Sweeps: sweeps.md
      - Border frequency: border.md
      - Engine mapping: mapping.md
      - Review and validate: validate.md
      - Column maps: column_map.md
      - Log formats: log-formats.md
      - Robustness (folders, disks, kills): robustness.md
      - Security (sessions, floods, SecOC): security.md
      - As a library: library.md
  - The model:
      - SI engine (chapter 5): model.md
      - TES tables: tes-tables.md
      - Catalyst: catalyst.md
      - Diesel (chapter 4): diesel.md
      - Hybrid drive cycles: hybrid.md
      - Faults: faults.md
  - Interfaces:
      - CAN: can.md
      - XCP: xcp.md
      - AK (analyser, sampler): ak.md
      - CAN client without bench: can-client.md
      - FMU of the engine: fmu.md
      - Signals: signals.md
  - Reference:
      - CLI: reference/cli.md
      - Parameters: reference/parameters.md
      - Signal catalogue: reference/signals.md
      - CAN frames: reference/can.md
      - Shipped experiments: reference/experiments.md
      - API: api.md
  - Results: results.md
  - Thesis checks: thesis-checks.md
  - Benchmarks: benchmarks.md
  - Performance: performance.md
  - Packaging: packaging.md
  - Architecture:
      - Overview: ARCHITECTURE.md
      - Layers: layers.md
      - Declared settings: settings.md
      - Run extensions: run-extensions.md
