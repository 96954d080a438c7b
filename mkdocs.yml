site_name: pbctune
site_description: Exponential-stability certificates and gain tuning for passivity-based control of mechanical systems
repo_name: pbctune
docs_dir: docs
strict: true
exclude_docs: |
  hooks/
theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight
hooks:
  - docs/hooks/cli_reference.py
markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.highlight
  - pymdownx.arithmatex:
      generic: true
plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [src]
          options:
            docstring_style: numpy
            docstring_options:
              warn_unknown_params: false
              warn_missing_types: false
            show_source: false
            show_root_heading: true
            show_signature_annotations: true
            separate_signature: true
            merge_init_into_class: true
            members_order: source
            filters: ["!^_"]
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Concepts:
      - The pipeline and the paper's equations: concepts.md
      - The paper: paper.md
      - Errata: errata.md
  - How-to guides:
      - Certify your URDF: howto/urdf.md
      - Your own model: howto/own-model.md
      - Tune for a rate: howto/tune.md
      - Uncertain parameters: howto/uncertain.md
      - Read a certificate: howto/read-certificate.md
      - IDA-PBC for an underactuated system: howto/ida-pbc.md
      - Simulate fast: howto/simulate.md
      - Warm starts and progress: howto/warm-starts.md
  - Gallery: gallery.md
  - Reference:
      - Command line: reference/cli.md
      - Python API: reference/api.md
      - Models: reference/models.md
  - About these docs: about-docs.md
