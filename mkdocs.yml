# The documentation site: `make docs` builds it with warnings as errors (CI runs it).
site_name: qnm-hw
docs_dir: docs
site_dir: build/site
strict: true
nav:
  - Home: index.md
  - Command line: command-line.md
  - Backends: backends.md
  - Environment: environment.md
  - The hybrid agent: hybrid.md
  - Calibration: calibration.md
  - Porting: porting.md
  - NIR readers: nir-readers.md
  - Baselines: baselines.md
  - Reliability: reliability.md
  - Robustness: robustness.md
  - Layout: layout.md
  - Design (policy object): design.md
  - Results: results.md
  - Claims: claims.md
  - Performance: performance.md
  - Fleets: fleets.md
  - Decisions:
      - Calibration record: decisions/calibration-record.md
      - Count-margin default: decisions/count-margin-default.md
      - Seed batches: decisions/seed-batches.md
      - The test suite's time: decisions/test-suite-time.md
  - API reference: api/index.md
validation:
  # Links to files outside docs/ (the README, bench/results, examples) are repository paths,
  # not pages; links between pages and to anchors are checked.
  links:
    not_found: warn
    absolute_links: warn
    unrecognized_links: warn
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          options:
            docstring_style: google
            show_source: false
            members_order: source
