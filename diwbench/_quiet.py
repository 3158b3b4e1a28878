"""Silence import-time chatter of optional back ends that diwbench does not use."""

import logging


def quiet_optional_imports() -> None:
    """MJX logs 'Failed to import warp' at import when the optional MuJoCo Warp back end is
    absent; diwbench uses MJX's JAX back end only, so that message is noise for our users."""

    class _NoWarp(logging.Filter):
        def filter(self, record: logging.LogRecord) -> bool:
            return "warp" not in record.getMessage()

    logging.getLogger().addFilter(_NoWarp())
    for handler in logging.getLogger().handlers:
        handler.addFilter(_NoWarp())
