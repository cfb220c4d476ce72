import sys

from tarp_cli.main import app

sys.exit(app())
