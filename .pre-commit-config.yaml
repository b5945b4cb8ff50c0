# `pre-commit install` once; then every commit runs the checks CI runs (.ci/lint: ruff, and
# mypy with the same configuration), with the tools of the environment the project is
# installed in (`pip install -e '.[test]'`), so the versions are CI's too.
repos:
  - repo: local
    hooks:
      - id: ci-lint
        name: ruff and mypy (.ci/lint)
        entry: .ci/lint
        language: system
        pass_filenames: false
        always_run: true
