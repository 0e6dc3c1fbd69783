"""``python -m flexcontact``: the ``flexcontact`` console script (``flexcontact._entry``)."""

from ._entry import main

main()
