# The documentation site: `mkdocs build --strict` (CI runs it via tests/test_docs_site.py).
# Install with `pip install -e '.[docs]'`; `mkdocs serve` previews it.
site_name: crank-cosim
site_description: Engine cranking of a heavy-duty truck as an FMI 2.0 co-simulation
docs_dir: docs
site_dir: site
strict: true

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight

extra_css:
  - stylesheets/extra.css

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            show_source: false
            show_root_heading: false
            show_root_toc_entry: false
            show_if_no_docstring: true
            show_signature_annotations: true
            separate_signature: true
            members_order: source
            heading_level: 2
            filters: ["!^_[^_]"]

nav:
  - Home: index.md
  - Tutorial: tutorial.md
  - Guide:
      - Commands and models: commands.md
      - The step check: step-check.md
      - Architecture: architecture.md
      - Battery model extensions: battery.md
      - Data formats: data-format.md
      - Foreign battery (PyBaMM): foreign-battery.md
      - On-board diagnosis: onboard.md
      - Compression spread: compression-spread.md
      - Estimation mathematics: estimation.md
      - Fleet diagnosis: fleet.md
      - Using the FMUs: using-fmus.md
      - Interoperability: interop.md
      - Errors: errors.md
      - Mutation check: mutation.md
  - API reference:
      - Overview: api/index.md
      - orchestrator:
          - orchestrator (package): api/orchestrator.md
          - adapters: api/orchestrator.adapters.md
          - archive: api/orchestrator.archive.md
          - checkpoint: api/orchestrator.checkpoint.md
          - cli: api/orchestrator.cli.md
          - communication_point: api/orchestrator.communication_point.md
          - communication_step: api/orchestrator.communication_step.md
          - compiled_step: api/orchestrator.compiled_step.md
          - console: api/orchestrator.console.md
          - errors: api/orchestrator.errors.md
          - fixed_step: api/orchestrator.fixed_step.md
          - fmi3_arrays: api/orchestrator.fmi3_arrays.md
          - fmi3_slave: api/orchestrator.fmi3_slave.md
          - fmi_types: api/orchestrator.fmi_types.md
          - graph: api/orchestrator.graph.md
          - input_binding: api/orchestrator.input_binding.md
          - inputs: api/orchestrator.inputs.md
          - lazy_exports: api/orchestrator.lazy_exports.md
          - loops: api/orchestrator.loops.md
          - master: api/orchestrator.master.md
          - options: api/orchestrator.options.md
          - plan: api/orchestrator.plan.md
          - pythonfmu_exit: api/orchestrator.pythonfmu_exit.md
          - recording: api/orchestrator.recording.md
          - results: api/orchestrator.results.md
          - run_state: api/orchestrator.run_state.md
          - slave: api/orchestrator.slave.md
          - ssp: api/orchestrator.ssp.md
          - startup_guard: api/orchestrator.startup_guard.md
          - step_control: api/orchestrator.step_control.md
          - stepping: api/orchestrator.stepping.md
          - system: api/orchestrator.system.md
          - validation: api/orchestrator.validation.md
      - cranking:
          - cranking (package): api/cranking.md
          - artifacts: api/cranking.artifacts.md
          - outputs: api/cranking.outputs.md
          - plots: api/cranking.plots.md
          - reference: api/cranking.reference.md
          - simulate: api/cranking.simulate.md
          - step_check: api/cranking.step_check.md
          - systems: api/cranking.systems.md
      - estimation:
          - estimation (package): api/estimation.md
          - canlog: api/estimation.canlog.md
          - capacity_test: api/estimation.capacity_test.md
          - checks: api/estimation.checks.md
          - csv_format: api/estimation.csv_format.md
          - execution: api/estimation.execution.md
          - final_estimate: api/estimation.final_estimate.md
          - fit_tasks: api/estimation.fit_tasks.md
          - figures: api/estimation.figures.md
          - formats: api/estimation.formats.md
          - identifiability: api/estimation.identifiability.md
          - joint: api/estimation.joint.md
          - joint_fit: api/estimation.joint_fit.md
          - mat_format: api/estimation.mat_format.md
          - model_error: api/estimation.model_error.md
          - multistart: api/estimation.multistart.md
          - onboard: api/estimation.onboard.md
          - optimiser: api/estimation.optimiser.md
          - outputs: api/estimation.outputs.md
          - pickle_log: api/estimation.pickle_log.md
          - profile_check: api/estimation.profile_check.md
          - profile_refit: api/estimation.profile_refit.md
          - progress: api/estimation.progress.md
          - record: api/estimation.record.md
          - record_columns: api/estimation.record_columns.md
          - record_metadata: api/estimation.record_metadata.md
          - report: api/estimation.report.md
          - residuals: api/estimation.residuals.md
          - sensors: api/estimation.sensors.md
          - space: api/estimation.space.md
          - speed_sensor: api/estimation.speed_sensor.md
          - stage_inputs: api/estimation.stage_inputs.md
          - stage_result: api/estimation.stage_result.md
          - stages: api/estimation.stages.md
          - structure: api/estimation.structure.md
          - tables: api/estimation.tables.md
          - uncertainty: api/estimation.uncertainty.md
          - units: api/estimation.units.md
          - verification: api/estimation.verification.md
          - weighting: api/estimation.weighting.md
          - window: api/estimation.window.md
      - diagnosis:
          - diagnosis (package): api/diagnosis.md
          - calibration: api/diagnosis.calibration.md
          - condition: api/diagnosis.condition.md
          - descent: api/diagnosis.descent.md
          - batch: api/diagnosis.batch.md
          - fleet_report: api/diagnosis.fleet_report.md
          - forecast: api/diagnosis.forecast.md
          - pipeline: api/diagnosis.pipeline.md
          - profile: api/diagnosis.profile.md
          - report: api/diagnosis.report.md
          - separability: api/diagnosis.separability.md
          - start_margin: api/diagnosis.start_margin.md
          - trend: api/diagnosis.trend.md
          - uncertainty: api/diagnosis.uncertainty.md
