import sys

from rigtwin.cli import main

if __name__ == "__main__":  # not when a spawned worker process imports this module (twin.planner.sweep_pool)
    sys.exit(main())
