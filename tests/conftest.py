"""Suite-wide hooks: start the slow mypy check in the background as soon as it is collected."""

from __future__ import annotations

from typing import Any


def pytest_collection_finish(session: Any) -> None:
    if any(item.nodeid.split("::")[0].endswith("test_typing.py") for item in session.items):
        import test_typing

        test_typing.start_mypy()


def pytest_sessionfinish(session: Any, exitstatus: int) -> None:
    import sys

    mod = sys.modules.get("test_typing")
    if mod is not None:
        mod.stop_mypy()
