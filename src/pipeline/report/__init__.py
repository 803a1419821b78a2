"""The report: the run's results as one self-contained HTML page and its Markdown twin.

``figures`` (matplotlib Figures and PNG bytes), ``tables`` (pandas DataFrames of text, and
the orderings of the paper checked against our numbers), ``paper`` (the paper's numbers as
data, with their sources), ``page`` (the page's items, and their HTML and Markdown) and
``build`` (the sections) are pure: they take loaded data and read no files; so are
``robot``, ``robot_tables`` and ``robot_figures``, the section on the robot experiment (the
virtual robot cell). ``readers`` reads and checks the input files and ``environment`` asks git
and the installed packages; ``pipeline.stages.report`` (``grind report``) decides what to
read and writes the outputs.
"""
