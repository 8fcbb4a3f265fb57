"""Writes TensorBoard's own Event message and everything it imports (summary.proto, histogram.proto,
tensor.proto, ...) as a serialized google.protobuf.FileDescriptorSet, read from the installed
`tensorboard` package's compiled protos (the wheel ships the _pb2 modules, not the .proto text).

tblog/build.rs generates its Rust messages from this set with prost-build, and tblog's test
`vendored_descriptors_are_the_pinned_tensorboards` checks that tblog/proto/tensorboard.binpb is
exactly what this prints, so a new tensorboard pin regenerates it with

    $MINDBRIDGE_PYTHON python/tb_descriptors.py > tblog/proto/tensorboard.binpb
"""

import sys

from google.protobuf import descriptor_pb2
from tensorboard.compat.proto import event_pb2


def main():
    fds = descriptor_pb2.FileDescriptorSet()
    seen = set()

    def add(fd):
        # dependencies first, as protoc orders a descriptor set
        if fd.name in seen:
            return
        seen.add(fd.name)
        for dep in fd.dependencies:
            add(dep)
        fd.CopyToProto(fds.file.add())

    add(event_pb2.DESCRIPTOR)
    sys.stdout.buffer.write(fds.SerializeToString(deterministic=True))


if __name__ == "__main__":
    main()
