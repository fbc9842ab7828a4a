"""Side-by-side checks of our baselines against their reference implementations.

One module per reference: the same initial states (or recorded frames) handed to the reference
and to our method, the figures side by side, one table row per case (docs/design.md,
"Crosschecks against reference implementations"); ``fieldctl crosscheck`` runs them all (:mod:`.report`).
"""
