site_name: mmopt
site_description: Reactive mobile manipulation with dynamic trajectory tracking
docs_dir: docs
strict: true
theme:
  name: material
hooks:
  - docs/hooks/reference.py
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            show_source: false
            show_root_heading: true
            heading_level: 3
nav:
  - Home: index.md
  - Guide:
      - Quick start: guide/quick_start.md
      - The command line: guide/command_line.md
      - Problem files: guide/problem_files.md
      - Outputs: guide/outputs.md
      - The laws: guide/laws.md
      - The robot: guide/robots.md
      - The QP controller: guide/qp.md
      - The MPC controller: guide/mpc.md
      - The verifier: guide/verifier.md
      - Time-optimal baselines: guide/timeopt.md
      - Sweeps: guide/sweeps.md
      - The simulator: guide/simulator.md
      - Notebooks and benchmarks: guide/notebooks_and_benchmarks.md
  - Reading of the paper: reading_of_the_paper.md
  - A differential-drive base: differential_base.md
  - Architecture: architecture.md
  - Problem-file reference: problem_file_reference.md
  - API reference: api.md
