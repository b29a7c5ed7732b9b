"""planning.evaluation: the end-to-end evaluation harness of the paper's Tables I and II.

Owns: the shipped assets and their loading (``assets``), the view banks that replay the test
split's feature tables or render views live (``classified``, ``live``), the runs of every table
row over seeds x surveys (``experiment``, with Ray workers in ``_ray``), the rows and the paper's
numbers (``tables``), figures, ``REPRODUCTION.md`` (``reproduction``) and the record of a
``planning survey`` run (``survey_record``).

May import planning proper, ``learn`` (torch, inside the functions that need it) and
``sonarsim``; planning proper (paths, surveys, metrics, the policy adapter) must not import this
package. Importing it loads nothing: import its modules.
"""
