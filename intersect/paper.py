"""The paper's numbers that more than one part of the toolkit uses, defined once (Bouton, Cosgun and
Kochenderfer, IEEE IV 2017). The config's defaults, the report's paper columns and the prediction
figures read them from here."""

DENSITY = 0.2  # vehicles per second entering the main road, both directions together (Table I)
TTC_THRESHOLD = 4.5  # s: the TTC policy's threshold (Section IV-C)
PREDICTION_HORIZON = 10  # prediction steps of PREDICTION_STEP: the prediction error of Section V, 2.5 s ahead
PREDICTION_STEP = 0.25  # s
PREDICTION_ERROR_M = 2.15  # m: the paper's mean prediction error at PREDICTION_HORIZON (Section V)
