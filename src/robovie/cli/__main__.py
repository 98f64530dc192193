import sys

from robovie.cli.main import main

sys.exit(main())
