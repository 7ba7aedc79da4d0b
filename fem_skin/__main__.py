import sys

from fem_skin.cli import main

sys.exit(main())
