"""``python -m bonesph`` = the ``bonesph`` command."""

from bonesph.cli import main

main()
