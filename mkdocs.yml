site_name: flexcontact
site_description: >-
  Simulation and passivity-based switching control of flexible-joint Lagrangian systems
  with unilateral constraints and impacts
docs_dir: docs
site_dir: site
strict: true

theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy

markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.highlight

nav:
  - Home: index.md
  - Guides:
      - Your own system: your-own-system.md
      - Robots from MJCF and URDF: mjcf.md
      - Theory, equation by equation: theory.md
      - Checking Proposition 2: stability.md
      - Reproducing Section 8: reproduction.md
      - Parameter sweeps: sweeps.md
      - Performance: performance.md
      - Architecture: architecture.md
  - API reference:
      - flexcontact: api/flexcontact.md
      - flexcontact.model: api/model.md
      - flexcontact.lcp: api/lcp.md
      - flexcontact.integrate: api/integrate.md
      - flexcontact.control: api/control.md
      - flexcontact.analysis: api/analysis.md
      - flexcontact.scenarios: api/scenarios.md
      - flexcontact.sweep: api/sweep.md
      - flexcontact.io: api/io.md
      - flexcontact.plots: api/plots.md
      - flexcontact.reproduce: api/reproduce.md
      - Command line and caches: api/cli.md

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [src]
          options:
            extensions:
              - scripts/griffe_equinox.py:EquinoxFields
              - scripts/griffe_equinox.py:EquinoxInit
            docstring_style: google
            scoped_crossrefs: true
            docstring_options:
              # The code annotates few parameters; the docstrings give types and shapes.
              warn_missing_types: false
              # A Returns section is one description, continued on unindented lines.
              returns_multiple_items: false
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            show_bases: false
            inherited_members: false
            members_order: source
            # Public names only; __call__ is kept (the gap of a constraint, a controller's
            # law, the task coordinates Q(X)).
            filters: ["!^_", "^__call__$"]
            merge_init_into_class: true
            show_signature_annotations: true
            separate_signature: true
            show_if_no_docstring: true
            heading_level: 1
            show_submodules: false
