import sys

from facemanifold.cli import main

sys.exit(main())
