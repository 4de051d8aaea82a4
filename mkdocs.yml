# The documentation site: `make docs` builds it into site/ (not committed), strictly and offline.
site_name: mrba_tune
site_description: From raw logs to tuned, deployable controller gains for a mobile balance-assistive robot
docs_dir: docs
site_dir: site
strict: true
exclude_docs: |
  hooks/
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
theme:
  name: material
  font: false          # system fonts: nothing is fetched when the pages are opened
  features:
    - navigation.sections
    - content.code.copy
hooks:
  - docs/hooks/cli_reference.py
  - docs/hooks/docstring_roles.py
markdown_extensions:
  - tables
  - toc:
      permalink: true
  - admonition
  - pymdownx.superfences
plugins:
  - search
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
            show_signature_annotations: true
            separate_signature: true
            members_order: source
            heading_level: 3
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Bring your own data: your-data.md
  - Commands: commands.md
  - File formats:
      - Drive log: formats/drive-log.md
      - Motor model: formats/motor-model.md
      - Human trajectory: formats/trajectory.md
      - Settings and drive: formats/settings.md
      - Gain file: formats/gain-file.md
      - Metrics: formats/metrics.md
      - Study file: formats/study.md
  - Results: results.md
  - Error contract: errors.md
  - Reports: reports.md
  - Python API: api.md
  - Developer notes: developer.md
