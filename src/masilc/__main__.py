import sys

from masilc.cli import main

sys.exit(main())
