"""The bag reader moved to ``nerfdyn_common.dataset`` (no simulator needed); this name stays for scripts."""

from nerfdyn_common.dataset import *  # noqa: F403
from nerfdyn_common.dataset import CorruptBagError, iter_messages, list_topics, load_episode  # noqa: F401
