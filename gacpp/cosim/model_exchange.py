# local placeholder until the Model Exchange host lands (never committed)
class ModelExchangeFmu:
    def __init__(self, *a, **k):
        raise NotImplementedError
