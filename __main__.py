"""python -m ciddp: the ciddp command line."""
from ciddp.controller.cli import entry

entry()
