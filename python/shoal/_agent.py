"""A multi-process run's agent process, started as ``python -m shoal._agent ARGS``: the
library's agent (what the ``agent`` binary runs), so that an installed package needs no
binary of its own. Its exit status is the agent's."""

import sys

from shoal._shoal import agent_main

if __name__ == "__main__":
    sys.exit(agent_main(sys.argv))
