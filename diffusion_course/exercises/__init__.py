"""Step-by-step exercises generated from the library's own solution regions.

``regions`` parses the ``### BEGIN SOLUTION <exercise>.<step>`` markers and
writes stubs, ``catalog`` orders the exercises as the course does,
``workspace`` writes a student's copies, ``overlay`` makes those copies shadow
the library, ``runner`` and ``checks`` judge each step, ``check`` runs an
exercise and formats its report, ``mutants`` proves the checkers catch and
name typical mistakes, ``notebook`` writes a Jupyter notebook per exercise, and
``cli`` is ``dcourse exercise``.

Adding an exercise (score matching and the predictor-corrector step, PSSMLT's
acceptance and normalisation, ...): mark its regions in the library code, add
its entry to ``catalog.yaml`` in course order, write ``checks/<id>.py`` with a
``@check`` per step that names the mistakes it recognises, and list at least
three of those mistakes in ``mutants.yaml``; the tests pick all of it up.

This ``__init__`` imports nothing: ``diffusion_course/__init__.py`` installs the
overlay (standard library only) before any library module is imported.
"""
