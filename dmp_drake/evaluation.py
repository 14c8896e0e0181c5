"""(in progress)"""


def add_arguments(parser):
    pass


def main(args):
    raise NotImplementedError("evaluation is not implemented yet")
