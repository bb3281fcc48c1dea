"""Optim: the stylization itself: the per-scale precomputation (``precompute``), the
objectives of each method (``objectives``), the step blurs and learning-rate schedule
(``pyramid``), the optimization loop and ``stylize`` (``optimize``) and checkpoints
(``checkpoint``).

(Named ``optim`` rather than ``stylize`` so that ``sb_mitsuba.stylize`` stays the public
function.) Imports every stage below it; it must not import outputs, batch or the CLI.
"""
