# The documentation site: the pages in docs/ and an API reference generated from the
# docstrings (mkdocstrings, Python handler). Build with:  mkdocs build --strict
site_name: jrider
site_description: Biomechanical horse-rider model and trajectory optimiser in JAX
docs_dir: docs
site_dir: build/site          # build/ is git-ignored
theme:
  name: mkdocs
  navigation_depth: 3
strict: true

nav:
  - Home: index.md
  - Design: design.md
  - The rider model: model.md
  - Saddle motion: saddle.md
  - The problem: problem.md
  - Against measured riders: riding.md
  - The solver: solver.md
  - Sweeps and multi-starts: sweep.md
  - Sweeps on a cluster: cluster.md
  - Derivatives of the optimum: sensitivity.md
  - Command line: cli.md
  - API reference:
      - jrider: api/index.md
      - jrider.physics: api/physics.md
      - jrider.saddle: api/saddle.md
      - jrider.problem: api/problem.md
      - jrider.solver: api/solver.md
      - jrider.sweep: api/sweep.md
      - jrider.inverse: api/inverse.md
      - jrider.report: api/report.md
      - jrider.plotting: api/plotting.md

markdown_extensions:
  - toc:
      permalink: true
  - tables
  - fenced_code

plugins:
  - search
  - autorefs
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: null
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            show_object_full_path: false
            show_signature_annotations: true
            separate_signature: true
            members_order: source
            filters: ["!^_"]
            show_submodules: false
            heading_level: 2

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
