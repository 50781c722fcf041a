class hduVector3Dd(list):  # noqa: N801  (the real one is a ctypes array of 3 doubles)
    def __init__(self):
        super().__init__([0.0, 0.0, 0.0])
