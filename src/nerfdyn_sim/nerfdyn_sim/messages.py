"""The message builders moved to ``nerfdyn_common.messages``; this name stays for scripts."""

from nerfdyn_common.messages import *  # noqa: F403
