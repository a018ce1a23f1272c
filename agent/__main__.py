import sys

from umca.agent.cli import main

sys.exit(main())
