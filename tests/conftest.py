# The controller package first: it sets what rerun reads when it is first imported (see its __init__).
import ciddp.controller  # noqa: F401
