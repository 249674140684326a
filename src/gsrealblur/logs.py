"""Logging for workflow scripts: everything to the rule's log file, the failure's reason also to the console."""

from __future__ import annotations

import contextlib
import logging
import sys
import traceback
from pathlib import Path
from typing import Iterator


@contextlib.contextmanager
def script_logging(log_path: str | Path | None, what: str) -> Iterator[logging.Logger]:
    """Send logging, warnings and stderr (progress bars) to ``log_path`` for the block.

    On an exception the traceback goes to the log, a one-line reason naming ``what`` goes to the
    console, and the exception is re-raised so Snakemake marks the job failed.
    """
    console = sys.stderr
    if log_path is None:
        logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
        yield logging.getLogger("gsrealblur")
        return
    Path(log_path).parent.mkdir(parents=True, exist_ok=True)
    with open(log_path, "w") as handle:
        root = logging.getLogger()
        for h in list(root.handlers):
            root.removeHandler(h)
        handler = logging.StreamHandler(handle)
        handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
        root.addHandler(handler)
        root.setLevel(logging.INFO)
        logging.captureWarnings(True)
        sys.stderr = handle
        try:
            yield logging.getLogger("gsrealblur")
        except BaseException as exc:
            traceback.print_exc(file=handle)
            console.write(f"ERROR {what}: {exc}\n  (details: {log_path})\n")
            raise
        finally:
            sys.stderr = console
            handle.flush()
