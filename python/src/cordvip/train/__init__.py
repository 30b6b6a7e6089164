"""Dataset, models, training and export of the CordViP policy."""
