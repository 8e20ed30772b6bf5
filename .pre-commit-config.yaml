# pre-commit hooks: the checks of `make lint` (and the layer rule), run from the
# workspace's own .venv through scripts/in-env, so nothing is downloaded and the versions
# are the pinned ones of requirements.txt. Set up once (CONTRIBUTING.md):
#   scripts/in-env pip install pre-commit && scripts/in-env pre-commit install
# Run by hand on everything: scripts/in-env pre-commit run --all-files
repos:
  - repo: local
    hooks:
      - id: ruff-check
        name: ruff check
        entry: scripts/in-env ruff check --force-exclude
        language: system
        types: [python]
      - id: ruff-format
        name: ruff format --check
        entry: scripts/in-env ruff format --check --force-exclude
        language: system
        types: [python]
      - id: mypy
        name: mypy (mypy.ini, the whole workspace)
        entry: scripts/in-env mypy
        language: system
        types: [python]
        pass_filenames: false
      - id: layer-rule
        name: layer rule (tests/workspace/test_architecture.py)
        entry: scripts/in-env python -m pytest -q -p no:cacheprovider tests/workspace/test_architecture.py
        language: system
        files: (\.py|package\.xml)$
        pass_filenames: false
