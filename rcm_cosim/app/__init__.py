"""The application: a scenario run as a closed loop, its metrics, and the paper's Table 1.

Modules
-------
closedloop  scenario -> system (plant FMUs + controller blocks) -> master run -> metrics and outputs
metrics     tip and RCM errors (RMSE, maximum) of a recording
table1      the eight cases of the paper's Table 1 (and the extra variants), run and tabulated
sweep       the runs of a sweep file on Dask distributed (a local cluster or any scheduler), their tables
"""
