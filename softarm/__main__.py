import sys

from softarm.cli import main

sys.exit(main())
