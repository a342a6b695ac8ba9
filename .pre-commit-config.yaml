# pre-commit hooks (pre-commit install): the checks .ci/run makes before the tests, run from the
# project's own venv (language: system), so they use the versions pyproject.toml's test extras pin
# and need no download.
repos:
  - repo: local
    hooks:
      - id: ruff-check
        name: ruff check
        entry: ruff check --force-exclude
        language: system
        types: [python]
      - id: ruff-format
        name: ruff format --check
        entry: ruff format --check --force-exclude
        language: system
        types: [python]
      - id: mypy
        name: mypy (aeb, analysis)
        entry: mypy
        language: system
        pass_filenames: false
        files: ^(aeb|analysis)/
