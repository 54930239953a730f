"""Pure statistics: numpy in, numbers out. No I/O, no printing, no model objects.

Modules: :mod:`.consistency` (NIS, NEES, chi-square bands, windows, multiple-window tests),
:mod:`.whiteness`, :mod:`.bias`, :mod:`.delay` (diagnostic toolkit).
"""
