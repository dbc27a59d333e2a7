site_name: idapbc-jax
site_description: A differentiable JAX simulator of IDA-PBC with Dahl friction compensation on a Furuta pendulum
docs_dir: docs
site_dir: site
strict: true

theme:
  name: material
  features:
    - navigation.sections
    - navigation.indexes
    - content.code.copy
    - search.highlight

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Guides:
      - The command line: guides/command-line.md
      - Identify the friction: guides/identify.md
      - Tune the gains: guides/tune.md
      - Domain of attraction: guides/doa.md
      - Your own rig: guides/rig.md
      - From Python: guides/python.md
  - Concepts:
      - Equations: equations.md
      - Errata of the printed paper: errata.md
      - The sampled-data twin: twin.md
      - Modelling choices: modelling.md
  - Notebooks:
      - Reproduce the paper: notebooks/01_reproduce_paper.ipynb
      - Identify Dahl friction: notebooks/02_identify_dahl.ipynb
      - Tune the gains: notebooks/03_tune_gains.ipynb
      - Domain of attraction: notebooks/04_domain_of_attraction.ipynb
  - API reference:
      - api/index.md
      - Core:
          - idapbc_jax: api/idapbc_jax.md
          - idapbc_jax.twin: api/twin.md
          - idapbc_jax.dynamics: api/dynamics.md
          - idapbc_jax.design: api/design.md
          - idapbc_jax.integrate: api/integrate.md
          - idapbc_jax.certificate: api/certificate.md
          - idapbc_jax.io: api/io.md
          - idapbc_jax.plots: api/plots.md
          - idapbc_jax.programs: api/programs.md
          - idapbc_jax.doa: api/doa.md
      - Applications:
          - identification: api/identification.md
          - tuning: api/tuning.md
  - The EMPS data: data.md
  - Benchmarks: benchmarks.md
  - How it is tested: testing.md

markdown_extensions:
  - admonition
  - attr_list
  - def_list
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.highlight
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true

plugins:
  - search
  - mkdocs-jupyter:
      execute: false
      include: ["notebooks/*.ipynb"]
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: ["."]
          options:
            extensions:
              - docs/griffe_public_aliases.py:PublicRedundantAliases
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            show_if_no_docstring: true
            show_submodules: false
            members_order: source
            docstring_style: sphinx
            heading_level: 2
            filters: public

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
