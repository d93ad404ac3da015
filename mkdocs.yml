# The documentation site: `make docs` builds it into out/site with --strict (CI does too), and
# `.venv/bin/mkdocs serve` serves it locally. Both come from the `docs` extra (pyproject.toml),
# which the flight install does not need.
site_name: encircle-companion
site_description: A MAVLink flight companion for multi-UAV dynamic encirclement (LMPC via feedback linearization)
docs_dir: docs
site_dir: out/site

# Material for MkDocs. Without mkdocs-material, `name: mkdocs` (plain MkDocs) builds the same pages.
theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
  palette:
    - scheme: default
      toggle: {icon: material/brightness-7, name: Dark mode}
    - scheme: slate
      toggle: {icon: material/brightness-4, name: Light mode}

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - How it works:
      - The method: how-it-works.md
      - The daemon: daemon.md
      - The emulated vehicle: emulator.md
  - Configuration:
      - Guide: configuration.md
      - Reference: configuration-reference.md
  - Commands: commands.md
  - Flying PX4 and ArduPilot: autopilots.md
  - Live missions and ground stations: missions.md
  - Deployment with systemd: deployment.md
  - Fault injection: faults.md
  - Testing: testing.md
  - Benchmarks: benchmarks.md
  - Status and known limits: status.md
  - The code map: layout.md

markdown_extensions:
  - tables
  - admonition
  - attr_list
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.highlight
  # The README's blocks that tests read from README.md (the Install block, the PX4-SIH-like set)
  # are included from there, so each has one copy: `--8<-- "README.md:NAME"`.
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true

# --strict turns every warning into a failure: a link to a missing page or anchor fails the build.
validation:
  nav:
    omitted_files: warn
    not_found: warn
  links:
    not_found: warn
    anchors: warn
    absolute_links: warn
    unrecognized_links: warn
