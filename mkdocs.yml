# The documentation site: the README as its front page (docs/site_hooks.py), every page of docs/.
# Build: python -m pip install -e '.[docs]' && mkdocs build --strict (CI does; a broken link or anchor fails).
site_name: asmc-cosim
site_description: FMI co-simulation components for robust trajectory tracking of wheeled mobile robots
docs_dir: docs
site_dir: build/site
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
hooks:
  - docs/site_hooks.py
exclude_docs: |
  conform_table.py
  site_hooks.py
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
markdown_extensions:
  - tables
  - admonition
  - toc:
      permalink: true
  - pymdownx.superfences
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [build/api-sources]  # docs/site_hooks.py lays the package out there
          options:
            show_source: false
            heading_level: 3
            show_root_heading: true
            members_order: source
nav:
  - Home: index.md
  - User guide:
      - Commands: commands.md
      - Scenarios and the master algorithm: scenarios.md
      - Sweeps: sweeps.md
      - Python API: python-api.md
  - The FMUs:
      - FMUs and interface tables: fmus.md
      - In other tools: other-tools.md
      - In a C or C++ tool: c-hosts.md
      - FMI behaviour and status policy: fmi.md
  - Checking any FMU (conform): conform.md
  - Design:
      - Control design: control.md
      - Architecture: architecture.md
      - Layout: layout.md
      - Reliability cases: reliability.md
      - Testing: testing.md
