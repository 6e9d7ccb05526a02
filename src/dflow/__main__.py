"""`python -m dflow <command> ...`: the `dflow` command (`dflow.cli`)."""

import sys

from dflow.cli import main

sys.exit(main())
