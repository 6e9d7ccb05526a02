name: ci
on:
  push:
  pull_request:
jobs:
  test:
    runs-on: ubuntu-latest
    timeout-minutes: 60
    steps:
      - uses: actions/checkout@v4
      - uses: actions/setup-python@v5
        with:
          python-version: "3.11"
      - name: Install the CPU build of torch first
        run: python -m pip install torch==2.13.0 --index-url https://download.pytorch.org/whl/cpu
      - name: Install dflow with its dev extra
        run: python -m pip install -e ".[dev]"
      - name: Lint
        run: ruff check .
      - name: Test (the README's test command)
        run: python -m pytest -q
