import sys

from grid.cli.main import main

sys.exit(main())
