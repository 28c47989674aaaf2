# Documentation site: `mkdocs serve` to browse, `mkdocs build --strict` in CI (offline: no plugin or theme
# feature fetches anything at build time). Tools: `pip install -e ".[docs]"` (also in `[all]`).
site_name: dmpc
site_description: Distributed model predictive control and fixed-time consensus for teams of cooperating robots
repo_name: dmpc
docs_dir: docs
site_dir: site
# Plain file names (page.html, not page/index.html): the built site also reads from disk without a server,
# and docs/benchmarks.md and docs/benchmarks/README.md get distinct addresses.
use_directory_urls: false
strict: true
exclude_docs: |
  *.py
# Links from pages to repository files outside docs/ become the files' paths on the site (see the hook's docstring).
hooks:
  - docs/reference/mkdocs_hooks.py

theme:
  name: material
  font: false            # no Google Fonts: the site uses system fonts and works offline
  palette:
    - scheme: default
      toggle: {icon: material/brightness-7, name: Dark mode}
    - scheme: slate
      toggle: {icon: material/brightness-4, name: Light mode}
  features:
    - navigation.sections
    - navigation.top
    - navigation.indexes
    - content.code.copy
    - search.highlight

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            extensions:
              - docs/reference/griffe_roles.py:SphinxRoles   # Sphinx roles in the docstrings -> links
            docstring_style: numpy
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            show_symbol_type_heading: true
            show_symbol_type_toc: true
            members_order: source
            filters: ["!^_"]
            show_if_no_docstring: false
            merge_init_into_class: true
            separate_signature: true
            show_signature_annotations: false
            heading_level: 2

markdown_extensions:
  - admonition
  - attr_list
  - md_in_html
  - tables
  - toc:
      permalink: true
  - pymdownx.details
  - pymdownx.highlight
  - pymdownx.inlinehilite
  - pymdownx.superfences:
      custom_fences:
        - name: mermaid
          class: mermaid
          format: !!python/name:pymdownx.superfences.fence_code_format

nav:
  - Home: index.md
  - Getting started:
      - Gallery of scenarios: gallery.md
      - For do-mpc users: do-mpc.md
      - Public API (overview): api.md
      - Architecture: architecture.md
      - Reliability (what is guaranteed): reliability.md
  - Methods:
      - Formulation: formulation.md
      - Communication graphs: graphs.md
      - Nonlinear MPC of unicycles: nmpc.md
      - Many unicycles in one call (team RTI): nmpc_team.md
      - Fixed-time consensus: fixedtime.md
      - Fixed-time unicycles: fixedtime_unicycle.md
      - Decentralised runtime: runtime.md
      - ROS 2 robots: ros2.md
  - Results:
      - Reproducing thesis chapter 3: reproduction.md
      - Horizon sweep: horizon_sweep.md
      - Fault matrix (loss, delay, dropout): fault_matrix.md
      - Scaling to 10,000 agents: scaling.md
      - Fixed-time versus DMPC: fixedtime_vs_dmpc.md
      - Fixed-time Monte Carlo study:
          - fixedtime/montecarlo.md
          - Table (linear protocols): fixedtime/montecarlo_table.md
          - Table (unicycles): fixedtime/unicycle/montecarlo_table.md
      - Kinematic versus MuJoCo physics:
          - physics.md
          - Tracking (physics-track): physics/physics-track.md
          - Leader-follower (physics-leader-follower): physics/physics-leader-follower.md
          - Swap (physics-swap): physics/physics-swap.md
  - Solvers and benchmarks:
      - Solvers: solvers.md
      - Benchmarks: benchmarks.md
      - Benchmark report: benchmarks/README.md
  - API reference:
      - reference/index.md
      - dmpc: reference/dmpc.md
      - Models: reference/models.md
      - Graphs: reference/graphs.md
      - Controllers: reference/controllers.md
      - Plants: reference/plants.md
      - Transports: reference/transports.md
      - Options, team, loop, record, runs, strategies: reference/loop.md
      - Results, metrics, I/O: reference/results.md
      - Scenarios: reference/scenarios.md
      - Runtime: reference/runtime.md
      - ROS 2: reference/ros2.md
      - Fixed-time protocols: reference/fixedtime.md
      - Solvers: reference/solvers.md
