/* QEMU mps3-an547 (Arm MPS3 FPGA image AN547, Cortex-M55, SSE-300).
 *
 * 0x00000000  ITCM, 512 KiB: the "flash" for code and constants (the vector
 *             table is at 0, QEMU's initial secure VTOR).
 * 0x20000000  DTCM, 512 KiB: RAM (.data, .bss with the arena, stack).
 * 0x28000000  QSPI flash, 8 MiB (ROM in QEMU): BLOB, the model blob written by
 *             the flasher (QEMU's -device loader) at a fixed address.
 * 0x60000000  DDR: FRAME, the prepared 224x224 input the host hands over.
 */
MEMORY
{
  FLASH : ORIGIN = 0x00000000, LENGTH = 512K
  RAM   : ORIGIN = 0x20000000, LENGTH = 512K
  BLOB  : ORIGIN = 0x28000000, LENGTH = 8M
  FRAME : ORIGIN = 0x60000000, LENGTH = 16M
}

_flash_start = ORIGIN(FLASH);
_ram_start = ORIGIN(RAM);
_blob_start = ORIGIN(BLOB);
_blob_end = ORIGIN(BLOB) + LENGTH(BLOB);
_frame_start = ORIGIN(FRAME);
_frame_end = ORIGIN(FRAME) + LENGTH(FRAME);
