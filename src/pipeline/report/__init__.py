"""The report: the run's results as one self-contained HTML page and its Markdown twin.

``figures`` (matplotlib Figures and PNG bytes), ``tables`` (pandas DataFrames of text, and
the orderings of the paper checked against our numbers), ``paper`` (the paper's numbers as
data, with their sources) and ``build`` (sections, HTML, Markdown) are pure: they take
loaded data and read no files. ``pipeline.stages.report`` (``grind report``) reads the
inputs and writes the outputs.
"""
