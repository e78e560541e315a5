"""Navigation with a behavioral repertoire: plan elites to a goal, adapt to damage (RTE / IT&E)."""
