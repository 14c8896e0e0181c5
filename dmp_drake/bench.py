"""(in progress)"""


def add_arguments(parser):
    pass


def main(args):
    raise NotImplementedError("bench is not implemented yet")
