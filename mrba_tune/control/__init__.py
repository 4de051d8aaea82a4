"""The controller: control law, extended state observers, PID, gain sets and the gain file, linear
stability analysis.
"""
