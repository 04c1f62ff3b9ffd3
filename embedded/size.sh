#!/usr/bin/env bash
# Flash and RAM of each firmware image of the embedded example (cawm-embedded-gaze: byol f16;
# cawm-embedded-context: cawm q8): flash = .vector_table + .text + .rodata + .data
# (the initial values of .data live in flash), RAM = .data + .bss + .uninit (static workspace
# included; the stack comes on top). Reads the ELF section headers with Python's standard
# library (no binutils needed; `llvm-size -A` on the same file gives the same numbers).
set -euo pipefail
cd "$(dirname "$0")"
# Where cargo put the images: CARGO_TARGET_DIR when set (relative to this folder, as cargo reads it).
target="${CARGO_TARGET_DIR:-target}"
for bin in cawm-embedded-gaze cawm-embedded-context; do
echo "$bin:"
python3 - "$target/thumbv7em-none-eabihf/release/$bin" <<'PY'
import struct, sys
data = open(sys.argv[1], 'rb').read()
assert data[:4] == b'\x7fELF' and data[4] == 1, 'a 32-bit ELF'
shoff, = struct.unpack_from('<I', data, 0x20)
shentsize, shnum, shstrndx = struct.unpack_from('<HHH', data, 0x2e)
secs = []
for i in range(shnum):
    name, typ, flags, addr, off, size = struct.unpack_from('<IIIIII', data, shoff + i * shentsize)
    secs.append((name, typ, flags, size))
stroff = struct.unpack_from('<IIIIII', data, shoff + shstrndx * shentsize)[4]
def nm(o): return data[stroff + o:data.index(b'\0', stroff + o)].decode()
sizes = {nm(n): s for n, t, f, s in secs if f & 2}  # SHF_ALLOC
for k in sorted(sizes): print(f'  {k:16} {sizes[k]:8} bytes')
flash = sum(sizes.get(k, 0) for k in ('.vector_table', '.text', '.rodata', '.data'))
ram = sum(sizes.get(k, 0) for k in ('.data', '.bss', '.uninit'))
print(f'flash {flash} bytes ({flash / 1024:.1f} KiB), RAM {ram} bytes ({ram / 1024:.1f} KiB) + stack')
PY
done
