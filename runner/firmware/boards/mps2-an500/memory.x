/* QEMU mps2-an500 (Arm MPS2 FPGA image AN500, Cortex-M7).
 *
 * 0x00000000  ZBT SSRAM1, 4 MiB: the "flash". Code and constants in FLASH,
 *             the model blob in BLOB (written by the flasher, here QEMU's
 *             -device loader, at a fixed address, so one image runs any model).
 * 0x20000000  ZBT SSRAM2/3, 4 MiB: RAM (.data, .bss with the arena, stack).
 * 0x60000000  PSRAM, 16 MiB: FRAME, the prepared 224x224 input the host hands
 *             over (on a real board: the camera's frame buffer).
 */
MEMORY
{
  FLASH : ORIGIN = 0x00000000, LENGTH = 512K
  BLOB  : ORIGIN = 0x00080000, LENGTH = 3584K
  RAM   : ORIGIN = 0x20000000, LENGTH = 4M
  FRAME : ORIGIN = 0x60000000, LENGTH = 16M
}

_flash_start = ORIGIN(FLASH);
_ram_start = ORIGIN(RAM);
_blob_start = ORIGIN(BLOB);
_blob_end = ORIGIN(BLOB) + LENGTH(BLOB);
_frame_start = ORIGIN(FRAME);
_frame_end = ORIGIN(FRAME) + LENGTH(FRAME);
