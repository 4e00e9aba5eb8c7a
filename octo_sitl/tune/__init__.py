"""Automated tuning of gain sets over campaign flights (`octo-sitl tune`, Optuna)."""
