# The documentation site: `mkdocs serve` (live preview) or `mkdocs build --strict` (into site/).
# It builds offline: no web fonts (font: false), no plugin that fetches anything.
site_name: railvbi
site_description: Railway vehicle-bridge interaction with localized Lagrange multipliers
docs_dir: docs
site_dir: site
use_directory_urls: true
exclude_docs: |
  examples/*.py

theme:
  name: material
  font: false
  features:
    - content.code.copy
    - navigation.indexes
    - navigation.sections
    - navigation.top
    - search.highlight
  palette:
    scheme: default

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [src]
          options:
            docstring_style: sphinx
            show_source: false
            show_if_no_docstring: false
            show_signature_annotations: true
            separate_signature: true
            members_order: source
            merge_init_into_class: true
            filters: ["!^_"]
            heading_level: 2
            show_root_heading: true
            show_root_full_path: false
            show_symbol_type_heading: true

markdown_extensions:
  - tables
  - admonition
  - attr_list
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
  - pymdownx.details
  - pymdownx.snippets:
      base_path: [!relative $config_dir]
      check_paths: true

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - User guide:
      - Scenarios: guide/scenarios.md
      - Trains: guide/trains.md
      - Damping: guide/damping.md
      - Speed sweeps: guide/sweeps.md
      - The EN dynamic check: guide/en1991.md
      - Results: guide/results.md
      - Wheel–rail contact: guide/contact.md
      - 3D: guide/3d.md
      - Bring your own bridge: guide/bridges.md
      - Checks: guide/checks.md
      - Checkpoints and resume: guide/checkpoints.md
      - Distributed runs: guide/distributed.md
      - Containers: guide/containers.md
      - Security: guide/security.md
      - Command line: guide/cli.md
      - Python API: guide/python-api.md
  - Examples:
      - examples/index.md
      - An HSLM check: examples/hslm-check.md
      - A closed-form verification: examples/closed-form.md
      - A distributed run and its replay: examples/distributed-replay.md
      - A 3D run with contact: examples/arch-contact.md
      - My OpenSees bridge under HSLM: examples/opensees-hslm.md
  - Theory:
      - theory/index.md
      - Formulation: formulation.md
      - Parameters: parameters.md
      - Verification: verification.md
      - Measured agreement: theory/measured.md
  - Reference:
      - Protocol: protocol.md
      - API: reference/api.md
      - Layout: reference/layout.md
  - Contributing: contributing.md
