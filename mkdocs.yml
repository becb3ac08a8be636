site_name: mfeplan
site_description: Manoeuvring flight envelopes and real-time trajectory planning for impaired aircraft
docs_dir: docs
strict: true
theme:
  name: material
  features:
    - navigation.sections
markdown_extensions:
  - tables
  - admonition
  - toc:
      permalink: true
plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: null
            show_source: false
            show_root_heading: false
            show_signature_annotations: true
            members_order: source
            filters: ["!^_"]
nav:
  - Home: index.md
  - Tutorial: tutorial.md
  - The main job: main-job.md
  - Guarantees: guarantees.md
  - The model: model.md
  - Trim: trim.md
  - The envelope database: database.md
  - The estimator: estimator.md
  - Failure kinds: failures.md
  - The planner: planner.md
  - Monte Carlo: montecarlo.md
  - File formats: formats.md
  - Layout: layout.md
  - Results by stop: history.md
  - API:
      - The aircraft seam: api/models-aircraft.md
      - The F-16: api/models-f16-model.md
      - Failures: api/models-failures.md
      - Trim: api/envelope-trim.md
      - Linear models: api/envelope-linear.md
      - The root finder: api/envelope-newton.md
      - The estimator: api/envelope-estimator.md
      - Slice tables: api/envelope-slices.md
      - Scenarios: api/planner-scenario.md
      - The co-simulation: api/planner-inflight.md
      - The optimal-control problem: api/planner-ocp.md
      - The envelope and the world as parameters: api/planner-parametric.md
      - The planner's roles: api/planner-roles.md
