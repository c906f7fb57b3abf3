/* The Cortex-M7 board profile (an STM32H743-class part: 2 MB flash, 1 MB RAM), on QEMU's
 * mps2-an500 memory map. A program that links here fits the real part. */
MEMORY
{
  FLASH : ORIGIN = 0x00000000, LENGTH = 2048K
  RAM   : ORIGIN = 0x20000000, LENGTH = 1024K
}
ENTRY(Reset_Handler)
_estack = ORIGIN(RAM) + LENGTH(RAM);
SECTIONS
{
  .vector_table : { KEEP(*(.vector_table)) } > FLASH
  .text : { *(.text .text.*) } > FLASH
  .rodata : ALIGN(64) { *(.rodata .rodata.*) } > FLASH
  .ARM.exidx : { *(.ARM.exidx .ARM.exidx.*) } > FLASH
  _sidata = LOADADDR(.data);
  .data : ALIGN(4) { _sdata = .; *(.data .data.*) . = ALIGN(4); _edata = .; } > RAM AT > FLASH
  .bss (NOLOAD) : ALIGN(8) { _sbss = .; *(.bss .bss.* COMMON) . = ALIGN(4); _ebss = .; } > RAM
  /* The stack grows down from the top of RAM; keep 64 KB free for it. */
  ASSERT(_ebss + 64K <= _estack, "RAM: .data + .bss leave less than 64 KB of stack")
  /DISCARD/ : { *(.ARM.attributes) *(.comment) }
}
