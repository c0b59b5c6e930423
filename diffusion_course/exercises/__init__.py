"""Step-by-step exercises generated from the library's own solution regions.

``regions`` parses the ``### BEGIN SOLUTION <exercise>.<step>`` markers and
writes stubs, ``catalog`` orders the exercises as the course does,
``workspace`` writes a student's copies, ``overlay`` makes those copies shadow
the library, ``runner`` and ``checks`` judge each step, ``mutants`` proves the
checkers catch and name typical mistakes, ``notebook`` writes a Jupyter
notebook per exercise, and ``cli`` is ``dcourse exercise``.

This ``__init__`` imports nothing: the overlay is installed from it when the
library is imported, so it must stay free of the library.
"""
