# The documentation site: the documents of docs/ and an API reference generated from the
# numpydoc docstrings (mkdocstrings). Built by .ci/run with `mkdocs build --strict`: a broken
# link or a docstring mkdocstrings cannot read fails CI. Locally: `mkdocs serve`.
site_name: fieldctl
site_description: Decentralized fixed-wing UAV swarm flight control, a CBF safety filter and the related-work baselines
docs_dir: docs
site_dir: build/site
strict: true
theme:
  name: mkdocs
nav:
  - Home: index.md
  - Design: design.md
  - Interpretation of the paper: interpretation.md
  - Scenarios: scenarios.md
  - Scenario reference: schema.md
  - Methods: methods.md
  - Learning environments: rl.md
  - Data contracts: data-contracts.md
  - Results: results.md
  - Limitations: limitations.md
  - References: references.md
  - Glossary: glossary.md
  - API reference:
      - Scenarios and runs (fieldctl): api/fieldctl.md
      - Safety filter (safety_filter): api/safety_filter.md
      - Methods and studies (comparisons): api/comparisons.md
markdown_extensions:
  - toc:
      permalink: true
  - tables
plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          options:
            docstring_style: numpy
            show_source: false
            show_root_heading: true
            heading_level: 2
            members_order: source
            filters: ["!^_"]
validation:
  links:
    not_found: warn
    anchors: warn
