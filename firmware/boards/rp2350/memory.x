/* Raspberry Pi Pico 2 (RP2350): 4 MiB flash; SRAM0-7 striped (512 KiB),
 * SRAM8-9 (4 KiB each) left unused. */
MEMORY {
    FLASH : ORIGIN = 0x10000000, LENGTH = 4096K
    RAM   : ORIGIN = 0x20000000, LENGTH = 512K
}

/* The boot ROM looks for an IMAGE_DEF block in the first 4 KiB of flash:
 * put it right after the vector table and start the code after it. */
SECTIONS {
    .start_block : ALIGN(4)
    {
        KEEP(*(.start_block));
    } > FLASH
} INSERT AFTER .vector_table;

_stext = ADDR(.start_block) + SIZEOF(.start_block);
