site_name: spinemocap
site_description: Spine motion capture with perforated kinesiology tape
docs_dir: docs
site_dir: site
strict: true
theme:
  name: mkdocs
markdown_extensions:
  - toc:
      permalink: true
  - tables
  - admonition
nav:
  - Overview: index.md
  - Architecture: architecture.md
  - Data model: data_model.md
  - Command line: cli.md
  - When things go wrong: failures.md
  - Calibration: calibration.md
  - Tape layouts: layouts.md
  - Plugins: plugins.md
  - Detection: detection.md
  - Edge selection: edge_selection.md
  - Model fitting: model_fitting.md
  - Tracking: tracking.md
  - Method presets: methods.md
  - Evaluation: evaluation.md
  - Synthetic captures: synth.md
  - Comparisons: comparisons.md
  - Export (C3D, TRC, OpenSim): export.md
  - Writing an exporter: writing_an_exporter.md
  - Benchmarks: benchmarks.md
