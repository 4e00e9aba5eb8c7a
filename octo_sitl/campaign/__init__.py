"""Monte Carlo campaigns over the in-process flight loop (`octo-sitl campaign`)."""
