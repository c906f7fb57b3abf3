/* The board profile: an STM32H743-class part, 2 MB of flash and 1 MB of RAM. QEMU's mps2-an500
   maps 4 MB of SRAM at 0x0 and 4 MB at 0x20000000; these regions stay inside the profile's
   limits, so a program that links here fits the real part. */
MEMORY
{
  FLASH : ORIGIN = 0x00000000, LENGTH = 2048K
  RAM   : ORIGIN = 0x20000000, LENGTH = 1024K
}
