"""The ``jaxmpm`` command: the top layer, imported by nothing else in the project."""

from ._main import build_parser as build_parser
from ._main import main as main
