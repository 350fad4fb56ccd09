# The documentation site: `make docs` (mkdocs build --strict) writes it to site/ (gitignored).
site_name: amv-codegen
site_description: Aerial manipulation vehicle (multirotor + serial arm) - symbolic model, generated C, hierarchical-control simulation
docs_dir: docs
site_dir: site
# file:// browsing of site/ (no server needed)
use_directory_urls: false
strict: true
validation:
  links:
    # a link to a missing page or heading is a warning, so `mkdocs build --strict` fails on it
    not_found: warn
    anchors: warn
    absolute_links: warn
    unrecognized_links: warn
# docs/figures/<example>/ holds what examples/ wrote (`make docs` runs them): its figures are shown,
# the run directories and generated models beside them are not part of the site
exclude_docs: |
  /figures/*/*/
  /figures/*/*.json
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [src, .]
          options:
            docstring_style: numpy
            show_source: false
            show_root_heading: true
            members_order: source
            filters: ["!^_"]
markdown_extensions:
  - tables
  - admonition
  - attr_list
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.snippets:
      # docs/benchmarks.md includes BENCHMARKS.md (written by `make bench`) from the repository root
      base_path: ["."]
      check_paths: true
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Tutorials:
      - tutorials/index.md
      - Reach a target: tutorials/reach.md
      - Fly a trajectory: tutorials/trajectory.md
      - Rotors: tutorials/rotors.md
      - Wind and faults: tutorials/wind-and-faults.md
      - Import a URDF: tutorials/urdf.md
      - Sweeps on Dask: tutorials/sweeps.md
      - Firmware: tutorials/firmware.md
      - Stability and tuning: tutorials/stability-tuning.md
      - Reinforcement learning: tutorials/rl.md
  - Reference:
      - Model file: model-file.md
      - Simulation and log format: simulation.md
      - Deriving models: derive.md
      - Rotors: rotors.md
      - Geometric attitude: geometric.md
      - Conditions: conditions.md
      - Replay: replay.md
      - Sweeps: sweeps.md
      - Reinforcement learning: rl.md
      - Processor-in-the-loop: pil.md
      - Runtime API: runtime-api.md
      - API reference: api.md
  - Conventions: conventions.md
  - Architecture: architecture.md
  - Benchmarks: benchmarks.md
