"""(in progress)"""


def add_arguments(parser):
    pass


def main(args):
    raise NotImplementedError("training is not implemented yet")
